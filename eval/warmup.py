"""Compile every numba kernel once, at install, so that the first mission runs at full speed.

`python -m eval.warmup` flies a few ticks of each built-in planner (two drones, with
intruders sampled) and writes nothing; numba caches what it compiles (`cache=True`), so the
missions after it start at once. `./dev` runs it after installing.
"""

from __future__ import annotations

import sys
import time


def warm_up(ticks: int = 3) -> float:
    """Fly `ticks` ticks of every built-in planner; returns the wall time (s)."""
    from eval.mission import MissionConfig, run_mission
    from planners import planner_names

    start = time.perf_counter()
    for name in planner_names():
        run_mission(MissionConfig(planner=name, agents=2, steps=ticks, points=200, city="tall-sparse",
                                  intruders=True, intruder_count=10))
    return time.perf_counter() - start


def main() -> int:
    wall = warm_up()
    print(f"urbansim: kernels compiled in {wall:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
