"""Intruder evaluation against the run it judges: cost of 10000 intruders of every strategy
and dwell beside the mission's own wall time (target: at most 10 %).

    python benchmarks/bench_intruders.py [--ticks 15000] [--agents 25] [--walk]
"""

from __future__ import annotations

import argparse
import time

from eval.intruders import VisitRecorder, evaluate
from eval.mission import MissionConfig, build_mission


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ticks", type=int, default=15000)
    p.add_argument("--agents", type=int, default=25)
    p.add_argument("--planner", default="ergodic")
    p.add_argument("--city", default="tall-dense")
    p.add_argument("--walk", action="store_true", help="intruders walk in at 1.4 m/s")
    args = p.parse_args()
    config = MissionConfig(city=args.city, planner=args.planner, agents=args.agents, steps=args.ticks,
                           intruders=True, intruder_walk_speed=1.4 if args.walk else None)
    recorder = VisitRecorder(config.points)
    mission = build_mission(config, observers=[recorder])
    sim = mission.simulation
    sim.reset()
    start = time.perf_counter()
    sim.run(config.steps)
    flight = time.perf_counter() - start
    start = time.perf_counter()
    history = recorder.history()
    out = evaluate(history, mission.metrics.points, config.tick, config.intruder_config(), mission.world.city)
    judge = time.perf_counter() - start
    print(f"{args.planner} x {args.agents} on {args.city}, {args.ticks} ticks: flight {flight:.1f} s wall; "
          f"{len(history.starts)} visits recorded")
    print(f"intruders: {config.intruder_count} per strategy and dwell, {len(out['capture'])} dwells x 3 strategies"
          f"{' walking' if args.walk else ''}: {judge:.2f} s = {100 * judge / flight:.1f} % of the flight "
          f"(target <= 10 %)")


if __name__ == "__main__":
    main()
