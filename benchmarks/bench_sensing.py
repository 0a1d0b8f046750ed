"""Sensing and metric cost per tick, beside MuJoCo ray casting and one tick of physics.

For 25 drones and 10000 ground points on tall-dense and short-dense: the fast camera
(`DownwardCamera.observe`), the metrics observer (`CoverageMetrics.on_tick`), the
`mj_multiRay` reference for the same rays, and the physics of one tick (25 `mj_step` with a
hover wrench) on the same world. All measured in one run after warm up; the ratios are the
numbers to read, since absolute times depend on the machine. The clock is this thread's CPU
time by default (steady on a shared machine; everything timed runs in this thread), wall
time with --clock wall.

    .venv/bin/python benchmarks/bench_sensing.py [--points 10000] [--agents 25] [--clock wall]
"""

from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np

from eval.metrics import CoverageMetrics
from urbansim import defaults
from urbansim.citygen import preset_city
from urbansim.sensing import DownwardCamera, reference_visibility, sample_ground_points
from urbansim.protocols import Targets, TickState
from urbansim.spec import MissionSpec
from urbansim.world import WorldConfig, build_world


CLOCK = time.thread_time


def per_call(fn, calls: int, repeats: int = 5) -> float:
    """Best-of-`repeats` mean seconds per call over `calls` calls."""
    best = float("inf")
    for _ in range(repeats):
        start = CLOCK()
        for _ in range(calls):
            fn()
        best = min(best, (CLOCK() - start) / calls)
    return best


def flight(world, rng: np.random.Generator, ticks: int) -> tuple[np.ndarray, np.ndarray]:
    """(ticks, n, 3) positions and (ticks, n, 4) quaternions: straight flights at cruise speed.

    From the world's start positions, each drone on its own heading at `U_MAX`, its height
    wandering inside the sensing band, tilted up to 10 deg; kinematic only (buildings are
    not avoided, which does not change the cost of seeing).
    """
    n = world.n_agents
    heading = rng.uniform(0, 2 * np.pi, n)
    step = defaults.U_MAX * defaults.TICK
    k = np.arange(1, ticks + 1)[:, None]
    pos = np.repeat(world.start_positions[None], ticks, axis=0)
    pos[:, :, 0] += k * step * np.cos(heading)
    pos[:, :, 1] += k * step * np.sin(heading)
    pos[:, :, 2] += 0.4 * np.sin(0.05 * k + rng.uniform(0, 2 * np.pi, n))
    axis = rng.normal(size=(ticks, n, 3))
    axis[:, :, 2] = 0.0
    axis /= np.linalg.norm(axis, axis=2, keepdims=True)
    half = np.radians(rng.uniform(0.0, 10.0, (ticks, n))) / 2
    quat = np.concatenate([np.cos(half)[..., None], np.sin(half)[..., None] * axis], axis=2)
    return pos, quat


def bench_city(name: str, n_agents: int, n_points: int) -> dict[str, float]:
    city = preset_city(name, 0)
    spec = MissionSpec(city=city)
    world = build_world(spec, WorldConfig(n_agents=n_agents, seed=0))
    rng = np.random.default_rng(0)
    points = sample_ground_points(city, n_points, rng)
    camera = DownwardCamera(spec, points)
    ticks = 64
    path_pos, path_quat = flight(world, rng, ticks)
    active = np.ones(n_agents, dtype=bool)
    camera.observe(path_pos[0], path_quat[0], active)  # compiles or loads the kernels
    counter = [0]

    def observe_tick() -> None:
        k = counter[0] % ticks
        counter[0] += 1
        camera.observe(path_pos[k], path_quat[k], active)

    t_observe = per_call(observe_tick, 2048)

    # the reference on the first pose of the flight, for the same (drone, point) pairs
    pos, quat = path_pos[0], path_quat[0]
    cams, radii, observing = camera.camera_state(pos, quat, active)
    ref = reference_visibility(world, cams, points, radii)
    rays = sum(int((((points - c[:2]) ** 2).sum(axis=1) <= r * r).sum()) for c, r in zip(cams, radii))
    agree = float((camera.visibility(cams, radii) == ref).mean())
    t_ref = per_call(lambda: reference_visibility(world, cams, points, radii), 20, repeats=3)
    seen_path = [camera.observe(path_pos[k], path_quat[k], active)[1] for k in range(ticks)]

    metrics = CoverageMetrics(points, spec, n_agents=n_agents, log_every=10)
    state = TickState(ticks=1, time=spec.tick, positions=pos, quaternions=quat,
                      velocities=np.zeros((n_agents, 3)), targets=Targets(pos.copy()),
                      observing=observing, seen=seen_path[0], rotor_thrust=np.zeros((n_agents, 4)),
                      impulse=np.zeros(n_agents), failed=np.zeros(n_agents, dtype=bool),
                      new_contacts=[], new_failures=[])
    tick = [0]

    def metric_tick(masks) -> None:
        tick[0] += 1
        state.ticks = tick[0]
        state.positions = path_pos[tick[0] % ticks]
        state.seen = masks[tick[0] % len(masks)]
        metrics.on_tick(state)

    metric_tick(seen_path)
    t_metrics = per_call(lambda: metric_tick(seen_path), 5000)
    # worst case: every point enters or leaves view every tick
    flip = [seen_path[0], ~seen_path[0]]
    t_metrics_worst = per_call(lambda: metric_tick(flip), 5000)

    substeps = spec.steps_per_tick
    model, data = world.model, world.data

    def physics_tick() -> None:
        for _ in range(substeps):
            mujoco.mj_step(model, data)

    world.reset()
    world.rotors.apply(np.full((n_agents, 4), world.vehicle.hover_rotor_thrust))  # xfrc persists
    physics_tick()
    t_physics = per_call(physics_tick, 40)
    return {"observe": t_observe, "metrics": t_metrics, "metrics_worst": t_metrics_worst, "reference": t_ref, "physics": t_physics,
            "rays": rays, "observing": int(observing.sum()), "agree": agree, "substeps": substeps}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=10000)
    parser.add_argument("--agents", type=int, default=25)
    parser.add_argument("--cities", nargs="+", default=["tall-dense", "short-dense"])
    parser.add_argument("--clock", choices=("cpu", "wall"), default="cpu")
    args = parser.parse_args()
    global CLOCK
    CLOCK = time.thread_time if args.clock == "cpu" else time.perf_counter
    print(f"{args.agents} drones, {args.points} ground points; microseconds per tick ({args.clock} time)")
    head = (f"{'city':<13}{'rays':>6}{'observe':>9}{'metrics':>9}{'(worst)':>9}{'mj_multiRay':>13}{'physics':>10}"
            f"{'ray/obs':>9}{'phys/obs':>9}{'phys/met':>9}{'agree':>9}")
    print(head)
    print("-" * len(head))
    for name in args.cities:
        r = bench_city(name, args.agents, args.points)
        us = {k: 1e6 * r[k] for k in ("observe", "metrics", "metrics_worst", "reference", "physics")}
        print(f"{name:<13}{r['rays']:>6}{us['observe']:>9.1f}{us['metrics']:>9.1f}{us['metrics_worst']:>9.1f}"
              f"{us['reference']:>13.1f}"
              f"{us['physics']:>10.1f}{r['reference'] / r['observe']:>9.1f}{r['physics'] / r['observe']:>9.1f}"
              f"{r['physics'] / r['metrics']:>9.1f}{100 * r['agree']:>8.3f}%")
    print(f"observe and metrics: mean over a 64-tick flight at {defaults.U_MAX} m/s; (worst): every point "
          f"changes state every tick; physics: {r['substeps']} mj_step (one {defaults.TICK} s tick); "
          "mj_multiRay: the reference on the same (drone, point) pairs; ratios from this one run")


if __name__ == "__main__":
    main()
