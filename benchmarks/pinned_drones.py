"""Pinned drones: the worst drone per cell of the paper's grid, for the dynamic planners.

A drone is pinned when its mean speed (path length / 60 s) over some 60 s window after the
first minute falls under 0.3 m/s. For every preset x team size x trial seed x dynamic
planner (lawnmower and the three ergodic methods) one mission is flown with default
settings, and one line printed: the slowest window of its slowest drone, when that window
ended, how many drones were pinned, and where the team's time went (share observing, share
flying freely in the band, and the largest other flight mode).

    python benchmarks/pinned_drones.py                        # the full grid: 5 x 3 x 3 x 4 missions
    python benchmarks/pinned_drones.py --presets tall-dense short-dense --agents 10 25 --seeds 0

Exit code 1 if any drone was pinned. Each 15000-tick mission takes 1 to 4 minutes on one core.
"""

from __future__ import annotations

import argparse
import sys

from eval.mission import MissionConfig, run_mission
from urbansim.citygen import preset_names

DYNAMIC = ("lawnmower", "ergodic", "biased-ergodic", "avoiding-ergodic")
PINNED = 0.3   # m/s


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--presets", nargs="+", default=preset_names())
    p.add_argument("--agents", type=int, nargs="+", default=[4, 10, 25])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--planners", nargs="+", default=list(DYNAMIC))
    p.add_argument("--ticks", type=int, default=15000)
    p.add_argument("--points", type=int, default=1000, help="metric points per map (speed only needs few)")
    p.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                   help="planner option for every mission (e.g. paper_blend=true for avoiding-ergodic)")
    args = p.parse_args(argv)
    options = []
    for pair in args.option:
        key, _, raw = pair.partition("=")
        options.append((key, {"true": True, "false": False}.get(raw.lower(), float(raw) if raw[:1].isdigit() else raw)))
    pinned_cells = 0
    print(f"{'city':<13}{'planner':<18}{'n':>3}{'seed':>5}{'worst m/s':>10}{'drone':>6}{'at s':>7}{'pinned':>7}"
          f"{'observe':>8}{'free':>6}  largest other mode")
    for city in args.presets:
        for n in args.agents:
            for seed in args.seeds:
                for planner in args.planners:
                    r = run_mission(MissionConfig(city=city, planner=planner, agents=n, steps=args.ticks, seed=seed,
                                                  points=args.points, planner_options=tuple(sorted(options))))
                    m = r.metrics
                    worst = m["slowest_window_speed_min"]
                    slow = [v for v in m["slowest_window_speed"] if v is not None and v < PINNED]
                    shares = m["mode_share"]
                    other = max((k for k in shares if k != "free" and shares[k] is not None),
                                key=lambda k: shares[k], default=None)
                    pinned_cells += bool(slow)
                    w = ("{:>10.2f}{:>6}{:>7.0f}".format(worst["speed"], worst["agent"], worst["window_end_time"])
                         if worst else f"{'-':>10}{'-':>6}{'-':>7}")
                    free = shares.get("free")
                    free_txt = "-" if free is None else format(free, ".0%")
                    other_txt = f"{other} {shares[other]:.0%}" if other else ""
                    print(f"{city:<13}{planner:<18}{n:>3}{seed:>5}{w}{len(slow):>7}{m['observing_share']:>8.1%}"
                          f"{free_txt:>6}  {other_txt}", flush=True)
    print(f"{pinned_cells} mission(s) with a drone under {PINNED} m/s over a 60 s window after the first minute")
    return 1 if pinned_cells else 0


if __name__ == "__main__":
    sys.exit(main())
