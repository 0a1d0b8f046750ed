"""CPU cost per mission tick with the physics steps flown from the controller's compiled
kernel (`urbansim.stepping`) against the Python loop of three calls a step.

Both missions are built and warmed up outside the timing, then flown taking turns `--chunk`
ticks at a time (so a neighbour's load falls on both alike), `--repeats` times; the ratio is
the median of the repeats' ratios. The share of ticks flown compiled is printed beside it
(the others stay in Python because their possible contacts could exceed MuJoCo's arena).

    .venv/bin/python benchmarks/bench_loop.py [--agents 14] [--city mixed] [--planner ergodic]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run as a script from anywhere

from eval.mission import MissionConfig, build_mission


class _Flight:
    def __init__(self, config: MissionConfig, compiled: bool) -> None:
        self.sim = build_mission(config).simulation
        self.sim.compiled_steps = compiled and self.sim.physics.available
        self.sim.reset()
        for _ in range(5):
            self.sim.step()
        self.cpu = 0.0
        self.ticks = 0
        self.compiled_ticks = 0

    def fly(self, ticks: int) -> None:
        sim = self.sim
        t0 = time.process_time()
        for _ in range(ticks):
            sim.step()
        self.cpu += time.process_time() - t0
        self.ticks += ticks
        if sim.compiled_steps and sim.gate is not None:
            # this tick's decision, read once per turn (outside the timing of the next)
            self.compiled_ticks += ticks * sim.physics.fits(sim.gate.possible_pairs())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, default=14)
    parser.add_argument("--ticks", type=int, default=1500)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--chunk", type=int, default=50)
    parser.add_argument("--city", default="mixed")
    parser.add_argument("--planner", default="ergodic")
    args = parser.parse_args(argv)
    config = MissionConfig(city=args.city, planner=args.planner, agents=args.agents, steps=args.ticks + 10)
    ratios, compiled_ms, python_ms, shares = [], [], [], []
    for _ in range(args.repeats):
        flights = [_Flight(config, True), _Flight(config, False)]
        for k, start in enumerate(range(0, args.ticks, args.chunk)):
            for i in ((0, 1) if k % 2 == 0 else (1, 0)):
                flights[i].fly(min(args.chunk, args.ticks - start))
        compiled, python = (f.cpu / f.ticks for f in flights)
        ratios.append(compiled / python)
        compiled_ms.append(1e3 * compiled)
        python_ms.append(1e3 * python)
        shares.append(flights[0].compiled_ticks / flights[0].ticks)
    print(f"{args.agents} drones, {args.city}, {args.planner}, {args.ticks} ticks, {args.repeats} repeats "
          f"(CPU time per tick)")
    print(f"  compiled steps {statistics.median(compiled_ms):.3f} ms, Python loop {statistics.median(python_ms):.3f} ms, "
          f"x{statistics.median(ratios):.3f} (repeats {', '.join(f'x{r:.3f}' for r in ratios)}); "
          f"ticks flown compiled (sampled each turn) {100 * statistics.median(shares):.0f} %")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
