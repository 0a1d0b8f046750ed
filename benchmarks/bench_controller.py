"""Cost of the cascade controller per physics step, beside bare physics on the same world.

For each swarm size n, one world (empty 100 m x 100 m city, drones hovering at 10 m):
  bare        rotors.apply(fixed hover command) + mj_step
  controlled  controller.step(k, qpos, qvel) + rotors.apply + mj_step
  controller  controller.step alone
timed in alternation (warm-up first, then the median of several repeats), so the ratio
controlled / bare comes from one run on one machine. Target at n = 25: ratio <= 1.6.

    .venv/bin/python benchmarks/bench_controller.py [--repeats 7] [--steps 2000]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import mujoco
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run as a script from anywhere

from controllers import CascadeController
from urbansim.city import City
from urbansim.protocols import Targets
from urbansim.world import WorldConfig, build_world

SIZES = (1, 10, 25, 100)
TARGET_N = 25
TARGET_RATIO = 1.6


def _time_bare(world, command, steps):
    model, data, apply, step = world.model, world.data, world.rotors.apply, mujoco.mj_step
    t0 = time.perf_counter()
    for _ in range(steps):
        apply(command)
        step(model, data)
    return (time.perf_counter() - t0) / steps


def _time_controlled(world, ctrl, steps, k0):
    model, data, apply, step = world.model, world.data, world.rotors.apply, mujoco.mj_step
    qpos, qvel, control = world.qpos, world.qvel, ctrl.step
    t0 = time.perf_counter()
    for k in range(k0, k0 + steps):
        apply(control(k, qpos, qvel))
        step(model, data)
    return (time.perf_counter() - t0) / steps


def _time_controller(world, ctrl, steps, k0):
    qpos, qvel, control = world.qpos, world.qvel, ctrl.step
    t0 = time.perf_counter()
    for k in range(k0, k0 + steps):
        control(k, qpos, qvel)
    return (time.perf_counter() - t0) / steps


def measure(n: int, steps: int, repeats: int) -> dict[str, float]:
    world = build_world(City("open", (100.0, 100.0), ()), WorldConfig(n_agents=n, start_altitude=10.0),
                        keep_spec=False)
    ctrl = CascadeController()
    ctrl.reset(world.vehicle, world.timestep, world.qpos, world.qvel)
    ctrl.set_targets(Targets(position=world.positions.copy()))
    command = np.full((n, 4), world.vehicle.hover_rotor_thrust)
    k = 0
    # warm-up: compile, fill caches, settle clocks
    _time_bare(world, command, steps // 2)
    _time_controlled(world, ctrl, steps // 2, k)
    k += steps // 2
    bare, controlled, alone = [], [], []
    for _ in range(repeats):
        bare.append(_time_bare(world, command, steps))
        controlled.append(_time_controlled(world, ctrl, steps, k))
        k += steps
        alone.append(_time_controller(world, ctrl, steps, k))
        k += steps
    b, c, a = statistics.median(bare), statistics.median(controlled), statistics.median(alone)
    spread = (max(controlled) - min(controlled)) / c
    return {"n": n, "bare_us": b * 1e6, "controlled_us": c * 1e6, "controller_us": a * 1e6,
            "ratio": c / b, "spread": spread}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7, help="timed repeats per size (median taken); default 7")
    parser.add_argument("--steps", type=int, default=2000, help="physics steps per repeat; default 2000")
    parser.add_argument("--sizes", type=int, nargs="+", default=list(SIZES), help=f"swarm sizes; default {SIZES}")
    args = parser.parse_args(argv)
    print(f"{'n':>4} {'bare us/step':>13} {'ctrl+phys us/step':>18} {'ctrl us/step':>13} {'ratio':>6}")
    ok = True
    for n in args.sizes:
        r = measure(n, args.steps, args.repeats)
        flag = ""
        if n == TARGET_N:
            ok = r["ratio"] <= TARGET_RATIO
            flag = f"  {'PASS' if ok else 'FAIL'} (target <= {TARGET_RATIO})"
        if r["spread"] > 0.2:
            flag += f"  (noisy: repeats spread {r['spread']:.0%})"
        print(f"{n:>4} {r['bare_us']:>13.2f} {r['controlled_us']:>18.2f} {r['controller_us']:>13.2f} "
              f"{r['ratio']:>6.2f}{flag}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
