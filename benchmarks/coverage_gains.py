"""Coverage and share of drone time observing, per preset and planner, for one or more gains files.

Flies every preset x planner x seed once per gains file (default settings otherwise, still
air) and prints a table of the means over the seeds: coverage % and, in brackets, the share
of drone-ticks the cameras observed. The README's coverage table comes from

    python benchmarks/coverage_gains.py --gains OLD.toml shipped --seeds 0 1

("shipped": assets/gains.toml). One seed of ergodic coverage in the dense cities moves by
several points with any small change of the flight, so compare means over seeds.
A 3000-tick mission of 10 drones takes 2 to 5 s on one core.
"""

from __future__ import annotations

import argparse
from collections import defaultdict

import numpy as np

from eval.mission import MissionConfig, run_mission
from urbansim.citygen import preset_names


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--gains", nargs="+", default=["shipped"], help="gains TOML files, or 'shipped'")
    p.add_argument("--presets", nargs="+", default=preset_names())
    p.add_argument("--planners", nargs="+", default=["ergodic", "lawnmower"])
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    p.add_argument("--agents", type=int, default=10)
    p.add_argument("--steps", type=int, default=3000)
    args = p.parse_args(argv)
    # (gains, preset, planner) -> [(coverage %, observing %)] over the seeds
    cells: dict[tuple[str, str, str], list[tuple[float, float]]] = defaultdict(list)
    for gains in args.gains:
        for city in args.presets:
            for planner in args.planners:
                for seed in args.seeds:
                    config = MissionConfig(city=city, planner=planner, agents=args.agents, steps=args.steps,
                                           seed=seed, gains=None if gains == "shipped" else gains).validate()
                    m = run_mission(config).metrics
                    cells[gains, city, planner].append((m["coverage_percent"], 100.0 * m["observing_share"]))
    print(f"coverage % (observing %), {args.agents} drones, {args.steps} ticks, mean over seeds {args.seeds}")
    print("| preset / planner | " + " | ".join(args.gains) + " |")
    print("|---" * (len(args.gains) + 1) + "|")
    for city in args.presets:
        for planner in args.planners:
            row = [np.mean(cells[g, city, planner], axis=0) for g in args.gains]
            print(f"| {city} {planner} | " + " | ".join(f"{c:.1f} ({o:.1f})" for c, o in row) + " |")
    for planner in args.planners:
        means = [np.mean([np.mean(cells[g, city, planner], axis=0) for city in args.presets], axis=0)
                 for g in args.gains]
        print(f"| mean {planner} | " + " | ".join(f"{c:.1f} ({o:.1f})" for c, o in means) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
