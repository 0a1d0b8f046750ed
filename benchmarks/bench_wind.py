"""Per-tick cost of the air and the estimator: a whole mission in still air against the same
mission in wind (mean wind, moderate Dryden turbulence, gusts) on the noisy estimate.

Both missions are built once, warmed up (kernels compiled), then flown in alternating
chunks of ticks; each cost is the best chunk (least disturbed by the rest of the
machine), so the ratio disturbed / still comes from one run on one machine. Target:
wind + noise cost at most 5 % more per tick. Downwash (O(n^2) pairs) is reported apart.

    .venv/bin/python benchmarks/bench_wind.py [--agents 10] [--ticks 300] [--rounds 6]
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run as a script from anywhere

from eval.mission import MissionConfig, build_mission

TARGET = 1.05
VARIANTS = {
    "still air": {},
    "wind + noise": dict(wind_speed=3.0, turbulence="moderate", gusts=True, gust_interval=10.0,
                         estimation_noise=True),
    "wind + noise + downwash + ground": dict(wind_speed=3.0, turbulence="moderate", gusts=True, gust_interval=10.0,
                                             estimation_noise=True, downwash=True, ground_effect=True),
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, default=10)
    parser.add_argument("--ticks", type=int, default=300, help="ticks timed per variant, over all rounds")
    parser.add_argument("--rounds", type=int, default=6)
    parser.add_argument("--city", default="tall-dense")
    args = parser.parse_args(argv)
    base = MissionConfig(city=args.city, agents=args.agents, steps=args.ticks + 50, points=2000)
    sims = {}
    for name, kw in VARIANTS.items():
        sim = build_mission(replace(base, **kw), profile=True).simulation
        sim.reset()
        for _ in range(30):  # compile, fill caches
            sim.step()
        sims[name] = sim
    per = max(1, args.ticks // args.rounds)
    best = {name: float("inf") for name in sims}
    flight = {name: float("inf") for name in sims}  # controller + rotors (air, estimate) + mj_step
    for _ in range(args.rounds):
        for name, sim in sims.items():
            sim.times = type(sim.times)()
            t0 = time.perf_counter()
            for _ in range(per):
                sim.step()
            best[name] = min(best[name], (time.perf_counter() - t0) / per)
            flight[name] = min(flight[name], (sim.times.control + sim.times.physics) / per)
    still = best["still air"]
    print(f"{args.agents} drones, {args.city}, best of {args.rounds} chunks of {per} ticks")
    print(f"  {'':<34} {'whole tick':>15}        {'flight loop':>15}")
    for name, cost in best.items():
        print(f"  {name:<34} {1e6 * cost:9.0f} us x{cost / still:.3f}   {1e6 * flight[name]:9.0f} us "
              f"x{flight[name] / flight['still air']:.3f}")
    print("(the whole tick includes the planner and sensing, which fly a different path in wind)")
    ratio = best["wind + noise"] / still
    loop = flight["wind + noise"] / flight["still air"]
    print(f"wind + noise: x{ratio:.3f} per tick, x{loop:.3f} per flight loop (target <= x{TARGET:.2f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
