"""Planner tick cost against the physics of the same tick, 25 drones on a preset.

For each registered planner: the mean wall time of one planner tick (core + separation +
flyOverBuildings or avoidance, i.e. the whole `plan()` the simulation loop calls), taken
over a closed-loop flight with the cascade controller in MuJoCo after a warm-up, beside
the mean time of the same tick's physics (25 `mj_step` calls on the 25-drone world).

    .venv/bin/python benchmarks/bench_planners.py [--preset tall-dense] [--agents 25] [--ticks 600]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from controllers import CascadeController
from eval.bench import bare_physics_seconds_per_step
from planners import make_planner, planner_names
from urbansim.citygen import preset_city
from urbansim.sim import Simulation
from urbansim.spec import MissionSpec
from urbansim.world import WorldConfig, build_world

TARGET_MS = 0.2   # per planner tick, all layers included


class Timed:
    """Wraps a planner and records the wall time of every plan() call."""

    def __init__(self, planner) -> None:
        self.planner = planner
        self.times: list[float] = []

    def reset(self, *args) -> None:
        self.planner.reset(*args)

    def plan(self, t, positions, velocities):
        start = time.perf_counter()
        out = self.planner.plan(t, positions, velocities)
        self.times.append(time.perf_counter() - start)
        return out


def physics_ms(world, substeps: int, ticks: int) -> float:
    """Bare physics of one tick on the same model: drones hovering on a fixed wrench."""
    return 1e3 * substeps * bare_physics_seconds_per_step(world, substeps * ticks)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="tall-dense")
    p.add_argument("--agents", type=int, default=25)
    p.add_argument("--ticks", type=int, default=600, help="measured ticks per planner (after 100 warm-up)")
    args = p.parse_args()
    city = preset_city(args.preset, 0)
    warm = 100
    rows = []
    for name in planner_names():
        world = build_world(MissionSpec(city=city), WorldConfig(n_agents=args.agents, seed=0))
        timed = Timed(make_planner(name))
        sim = Simulation(world, timed, CascadeController(), rng=np.random.default_rng(0))
        sim.run(warm + args.ticks)
        t = np.asarray(timed.times[warm:]) * 1e3
        phys = physics_ms(world, sim.substeps, 200)
        rows.append((name, t.mean(), np.median(t), np.percentile(t, 99), phys))
    print(f"{args.agents} drones on {args.preset}, {args.ticks} ticks each after {warm} warm-up; "
          f"planner tick target <= {TARGET_MS} ms")
    print(f"{'planner':<18}{'mean ms':>9}{'median':>9}{'p99':>9}{'physics ms':>12}{'planner/physics':>17}")
    for name, mean, med, p99, phys in rows:
        flag = "" if mean <= TARGET_MS else "  over target"
        print(f"{name:<18}{mean:>9.3f}{med:>9.3f}{p99:>9.3f}{phys:>12.3f}{mean / phys:>17.3f}{flag}")


if __name__ == "__main__":
    main()
