"""What the flight log (DIR/run.mcap at the default rates) costs a 25-drone run.

Flies one mission with the log on and times, in the same run, the logger's share of every
tick (its `on_tick`, plus opening and closing the file) against the rest of the tick
(planner, controller, physics, sensing, metrics): the ratio is the log's added wall time.
The file size per tick, measured, is extrapolated to a 15000-tick mission (pass
--steps 15000 to measure it instead). The clock is this thread's CPU time (steady on a
shared machine; the logger compresses in this thread), wall time with --clock wall.

    .venv/bin/python benchmarks/bench_logging.py [--steps 300] [--agents 25] [--clock wall]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from eval.logs import LOG_FILE, LogConfig, MissionLog
from eval.mission import MissionConfig, build_mission

BUDGET_SHARE = 0.10        # the log may add at most this to a run's wall time
BUDGET_BYTES = 100e6       # a 15000-tick, 25-drone log at most this big
FULL_MISSION = 15000


class Timed:
    """Wraps an observer and adds up the time its `on_tick` takes."""

    def __init__(self, inner: MissionLog, clock) -> None:
        self.inner, self.clock, self.seconds, self.on = inner, clock, 0.0, False

    def on_tick(self, state) -> None:
        if not self.on:  # warming up
            return
        t0 = self.clock()
        self.inner.on_tick(state)
        self.seconds += self.clock() - t0


def end_to_end(config: MissionConfig, repeats: int = 2) -> None:
    """Wall time of whole `run_mission(config, DIR)` calls, log on and off, interleaved; best of `repeats`."""
    from eval.mission import run_mission

    best = {True: float("inf"), False: float("inf")}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(repeats):
            for on in (False, True):
                start = time.perf_counter()
                run_mission(config, Path(tmp) / f"{r}{on}", log=LogConfig(log=on))
                best[on] = min(best[on], time.perf_counter() - start)
    share = best[True] / best[False] - 1.0
    print(f"whole run (wall, best of {repeats}): {best[False]:.2f} s without the log, {best[True]:.2f} s with: "
          f"{100 * share:+.1f} % (budget {100 * BUDGET_SHARE:.0f} %): {'ok' if share <= BUDGET_SHARE else 'OVER'}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--agents", type=int, default=25)
    parser.add_argument("--planner", default="ergodic")
    parser.add_argument("--city", default="tall-dense")
    parser.add_argument("--clock", choices=("cpu", "wall"), default="cpu")
    parser.add_argument("--end-to-end", action="store_true",
                        help="also time whole run_mission calls (build, fly, figure, files) with and without the log")
    args = parser.parse_args()
    clock = time.thread_time if args.clock == "cpu" else time.perf_counter
    config = MissionConfig(planner=args.planner, agents=args.agents, steps=args.steps, city=args.city,
                           points=10000)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / LOG_FILE
        log = MissionLog(path, LogConfig())
        timed = Timed(log, clock)
        mission = build_mission(config, [timed])
        sim = mission.simulation
        sim.reset()
        for _ in range(10):  # warm up the jitted kernels (the metrics row's at tick 10) before timing
            sim.step()
        sim.reset()
        t0 = clock()
        log.start(mission, {})
        opened = clock() - t0
        timed.on = True
        start = clock()
        for _ in range(config.steps):
            sim.step()
        loop = clock() - start
        t0 = clock()
        log.close(mission.metrics.final())
        closed = clock() - t0
        size = path.stat().st_size
    rest = loop - timed.seconds
    per_tick = timed.seconds / rest
    fixed = opened + closed
    bytes_per_tick = size / config.steps  # the file's fixed part counted per tick too: an overestimate
    full = bytes_per_tick * FULL_MISSION
    print(f"{args.agents} drones, {args.city}, {args.planner}, {config.steps} ticks, clock: {args.clock}")
    print(f"mission without the log: {rest:8.3f} s  ({1e3 * rest / config.steps:.3f} ms a tick)")
    print(f"log: {1e3 * timed.seconds / config.steps:.3f} ms a tick, open + close {1e3 * fixed:.1f} ms once")
    print(f"log adds {100 * per_tick:.1f} % to each tick (budget {100 * BUDGET_SHARE:.0f} %): "
          f"{'ok' if per_tick <= BUDGET_SHARE else 'OVER'}; with open and close, "
          f"{100 * (timed.seconds + fixed) / rest:.1f} % of this {config.steps}-tick mission")
    if args.end_to_end:
        end_to_end(config)
    print(f"log size {size / 1e6:.2f} MB = {bytes_per_tick / 1e3:.2f} kB a tick -> {full / 1e6:.1f} MB for "
          f"{FULL_MISSION} ticks (budget {BUDGET_BYTES / 1e6:.0f} MB): {'ok' if full <= BUDGET_BYTES else 'OVER'}")


if __name__ == "__main__":
    main()
