"""CPU cost per mission tick of the air and the estimator: the same mission in still air
against mean wind + moderate Dryden turbulence + gusts on the noisy estimate (and, apart,
with downwash and ground effect too).

Each variant's mission is built and warmed up (kernels compiled) outside the timing, then
all are flown `--ticks` ticks taking turns `--chunk` ticks at a time, so load from
neighbours falls on every variant alike; that is repeated `--repeats` times, and each cost
is the median over its repeats. Time is the process's CPU time (`time.process_time`): the machine
is shared, so wall time measures the neighbours. Target: wind + noise cost at most 5 %
more per tick than still air, in light turbulence; moderate turbulence (at the low sensing
altitude: sigma_u about 3 m/s) blows drones into walls, and a flight with contacts pays
MuJoCo's contact solver and bookkeeping, which is the flight's cost, not the air's: the
contact count is printed beside each cost. `--stages` also splits each tick into the simulation's stages
(on CPU time, which adds the clock reads' cost to every stage).

    .venv/bin/python benchmarks/bench_wind.py [--agents 14] [--ticks 1500] [--repeats 3]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run as a script from anywhere

from eval.mission import MissionConfig, build_mission

TARGET = 1.05
WINDY = dict(wind_speed=3.0, turbulence="light", gusts=True, gust_interval=10.0, estimation_noise=True)
VARIANTS = {
    "still air": {},
    "wind + noise": WINDY,
    "wind + noise + downwash + ground": dict(WINDY, downwash=True, ground_effect=True),
    "moderate turbulence + noise": dict(WINDY, turbulence="moderate"),
}


class _Flight:
    """One variant's mission, built and warmed up (kernels compiled) outside the timing."""

    def __init__(self, config: MissionConfig, stages: bool) -> None:
        self.sim = build_mission(config, profile=stages).simulation
        self.sim.reset()
        for _ in range(5):  # compile, fill caches
            self.sim.step()
        if stages:
            self.sim.times = type(self.sim.times)()
        self.cpu = 0.0
        self.ticks = 0
        self.contacts = 0

    def fly(self, ticks: int) -> None:
        t0 = time.process_time()
        for _ in range(ticks):
            self.contacts += len(self.sim.step().new_contacts)
        self.cpu += time.process_time() - t0
        self.ticks += ticks

    def split(self) -> dict[str, float]:
        times = self.sim.times
        return {k: v / self.ticks for k, v in times.as_dict().items()} if times is not None else {}


def _fly_interleaved(configs: list[MissionConfig], ticks: int, chunk: int, stages: bool) -> list[_Flight]:
    """Fly every variant `ticks` ticks, taking turns `chunk` ticks at a time (the order
    rotating each round), so a neighbour's load falls on all variants alike."""
    flights = [_Flight(c, stages) for c in configs]
    for k, start in enumerate(range(0, ticks, chunk)):
        for i in range(len(flights)):
            flights[(i + k) % len(flights)].fly(min(chunk, ticks - start))
    return flights


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, default=14)
    parser.add_argument("--ticks", type=int, default=1500)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--chunk", type=int, default=50, help="ticks each variant flies in its turn")
    parser.add_argument("--city", default="mixed")
    parser.add_argument("--planner", default="ergodic")
    parser.add_argument("--variants", default=",".join(VARIANTS), help="comma separated names of VARIANTS")
    parser.add_argument("--stages", action="store_true", help="split each tick into stages (CPU time)")
    args = parser.parse_args(argv)
    if args.stages:
        import urbansim.sim

        urbansim.sim._time.perf_counter = time.process_time  # type: ignore[attr-defined]
    names = [v for v in args.variants.split(",") if v]
    base = MissionConfig(city=args.city, planner=args.planner, agents=args.agents, steps=args.ticks + 10)
    costs: dict[str, list[float]] = {name: [] for name in names}
    splits: dict[str, list[dict[str, float]]] = {name: [] for name in names}
    contacts: dict[str, int] = {}
    for _ in range(args.repeats):
        flights = _fly_interleaved([replace(base, **VARIANTS[name]) for name in names], args.ticks, args.chunk,
                                   args.stages)
        for name, flight in zip(names, flights):
            costs[name].append(flight.cpu / flight.ticks)
            splits[name].append(flight.split())
            contacts[name] = flight.contacts
    still = statistics.median(costs[names[0]])
    print(f"{args.agents} drones, {args.city}, {args.planner}, {args.ticks} ticks, median of {args.repeats} "
          f"(CPU time per tick)")
    for name in names:
        cost = statistics.median(costs[name])
        spread = (max(costs[name]) - min(costs[name])) / cost
        line = (f"  {name:<34} {1e3 * cost:8.3f} ms x{cost / still:.3f}  (spread {100 * spread:.1f} %, "
                f"{contacts[name]} contacts)")
        if args.stages:
            stage = {k: statistics.median(s[k] for s in splits[name]) for k in splits[name][0]}
            line += "  " + " ".join(f"{k} {1e3 * v:.3f}" for k, v in stage.items())
        print(line)
    if "wind + noise" in costs and names[0] == "still air":
        # paired: each repeat's variants flew side by side, so their ratio shares its load
        ratios = [w / s for w, s in zip(costs["wind + noise"], costs["still air"])]
        print(f"wind + noise: x{statistics.median(ratios):.3f} per tick, median of the repeats' ratios "
              f"{', '.join(f'x{r:.3f}' for r in ratios)} (target <= x{TARGET:.2f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
