"""Fly every planner on every preset and report contacts, failures and guard clips.

A safety sweep, not a timed benchmark: each line is one mission's outcome. Any contact,
failure or clipped target is a finding worth a closer look. Exit code 1 if there was any.

    python benchmarks/sweep_safety.py --agents 25 --ticks 1200 --seeds 0 1
"""

from __future__ import annotations

import argparse
import sys

from eval.mission import MissionConfig, run_mission
from planners import planner_names
from urbansim.citygen import preset_names


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--agents", type=int, default=25, help="drones per mission")
    p.add_argument("--ticks", type=int, default=1200, help="ticks per mission (0.1 s each)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0], help="trial seeds")
    p.add_argument("--points", type=int, default=2000, help="metric points per map")
    args = p.parse_args(argv)
    findings = 0
    print(f"{'city':<13}{'planner':<18}{'seed':>4}{'cover %':>9}{'bldg':>6}{'drone':>6}{'ground':>7}"
          f"{'failed':>7}{'clips':>6}{'RTF':>6}")
    for city in preset_names():
        for planner in planner_names():
            for seed in args.seeds:
                r = run_mission(MissionConfig(city=city, planner=planner, agents=args.agents, steps=args.ticks,
                                              seed=seed, points=args.points))
                m = r.metrics
                bad = (m["building_contacts"] + m["agent_contacts"] + m["ground_contacts"] + len(m["failures"])
                       + m.get("target_clips", 0))
                findings += bad > 0
                print(f"{city:<13}{planner:<18}{seed:>4}{m['coverage_percent']:>9.1f}{m['building_contacts']:>6}"
                      f"{m['agent_contacts']:>6}{m['ground_contacts']:>7}{len(m['failures']):>7}"
                      f"{m.get('target_clips', 0):>6}{r.real_time_factor:>6.0f}" + ("  <-" if bad else ""),
                      flush=True)
    print(f"{findings} mission(s) with a contact, failure or clipped target")
    return 1 if findings else 0


if __name__ == "__main__":
    sys.exit(main())
