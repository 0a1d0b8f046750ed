"""`urbansim bench`: the whole mission's cost beside bare MuJoCo, per stage, in one run.

Every number is a ratio or a rate measured in the same process and the same minute, since
this kind of machine is noisy; nothing here asserts a threshold, it reports one.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path
from typing import Any, Callable, Sequence

import mujoco
import numpy as np

from eval.mission import MissionConfig, build_mission
from eval.outputs import check_file
from urbansim.atomic import write_atomic
from urbansim.errors import ConfigError

TARGET_COST_RATIO = 2.0
TARGET_RTF = 100.0


def rss_mb() -> float:
    """Resident set size of this process now, MB (Linux /proc)."""
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def bare_physics_seconds_per_step(world: Any, n_steps: int) -> float:
    """Wall seconds per `mj_step` of the same model with a fixed hover wrench."""
    world.reset()
    hover = np.full((world.n_agents, 4), world.vehicle.hover_rotor_thrust)
    world.rotors.apply(hover)  # sets xfrc once; bare physics keeps it
    model, data = world.model, world.data
    for _ in range(50):
        mujoco.mj_step(model, data)
    start = time.perf_counter()
    for _ in range(n_steps):
        mujoco.mj_step(model, data)
    return (time.perf_counter() - start) / n_steps


def measure_mission(config: MissionConfig, ticks: int, warmup: int = 20, rounds: int = 6) -> dict[str, Any]:
    """Fly `ticks` profiled ticks after a warm-up, in `rounds` chunks interleaved with bare
    physics on a twin world of the same model; each cost is the best chunk (least disturbed
    by the rest of the machine), and the spread between chunks is reported beside it."""
    mission = build_mission(config, profile=True)
    twin = build_mission(config).world
    sim = mission.simulation
    sim.reset()
    for _ in range(warmup):  # compiles kernels, fills caches
        sim.step()
    per_round = max(1, ticks // rounds)
    mission_tick, bare_tick, stage_rounds = [], [], []
    for _ in range(rounds):
        sim.times = type(sim.times)()
        start = time.perf_counter()
        for _ in range(per_round):
            sim.step()
        mission_tick.append((time.perf_counter() - start) / per_round)
        stage_rounds.append({k: v / per_round for k, v in sim.times.as_dict().items()})
        bare_tick.append(bare_physics_seconds_per_step(twin, per_round * sim.substeps) * sim.substeps)
    best = int(np.argmin(mission_tick))
    wall, bare = mission_tick[best], min(bare_tick)
    return {
        "city": config.city, "agents": config.agents, "planner": config.planner, "ticks": per_round * rounds,
        "rtf": config.tick / wall, "bare_rtf": config.tick / bare, "cost_ratio": wall / bare,
        "spread": max(mission_tick) / min(mission_tick),
        "per_tick_us": {k: 1e6 * v for k, v in stage_rounds[best].items()},
        "bare_physics_per_tick_us": 1e6 * bare,
        "per_drone_tick_us": 1e6 * wall / config.agents,
    }


def memory_growth(config: MissionConfig, short: int, long: int) -> dict[str, float]:
    mission = build_mission(config)
    sim = mission.simulation
    sim.reset()
    sim.run(short)
    rss_short = rss_mb()
    sim.run(long - short)
    rss_long = rss_mb()
    return {"ticks_short": short, "ticks_long": long, "rss_short_mb": rss_short, "rss_long_mb": rss_long,
            "growth_mb": rss_long - rss_short}


def run_benchmark(quick: bool = False, planners: Sequence[str] = ("ergodic",),
                  log: Callable[[str], None] = print) -> dict[str, Any]:
    ticks = 100 if quick else 600
    planner = planners[0]
    base = MissionConfig(agents=25, planner=planner, steps=ticks)
    report: dict[str, Any] = {"missions": [], "scaling": [], "memory": None, "large": None}
    log(f"mission cost, {base.agents} drones, {ticks} ticks each (after warm-up); per-tick stage costs in us")
    header = (f"{'city':<12}{'planner':<18}{'RTF':>5}{'bare RTF':>9}{'cost/bare':>10}  "
              f"{'physics':>8}{'control':>8}{'planner':>8}{'sensing':>8}{'metrics':>8}{'other':>7}")
    log(header)
    for city in ("tall-dense", "short-dense"):
        for name in planners:
            r = measure_mission(replace(base, city=city, planner=name), ticks)
            report["missions"].append(r)
            s = r["per_tick_us"]
            log(f"{city:<12}{name:<18}{r['rtf']:>5.0f}{r['bare_rtf']:>9.0f}{r['cost_ratio']:>10.2f}  "
                f"{s['physics']:>8.0f}{s['control']:>8.0f}{s['planner']:>8.0f}{s['sensing']:>8.0f}"
                f"{s['metrics']:>8.0f}{s['other']:>7.0f}"
                + (f"  (noisy: chunks differ {r['spread']:.2f}x)" if r["spread"] > 1.3 else ""))
    log(f"targets: cost/bare <= {TARGET_COST_RATIO}, RTF >= {TARGET_RTF}")

    log("\nscaling on mixed: per-drone cost of one tick")
    for n in (10, 100):
        r = measure_mission(replace(base, city="mixed", agents=n), 50 if quick else 200)
        report["scaling"].append(r)
        log(f"  n={n:<4} {r['per_drone_tick_us']:8.1f} us/drone/tick  (RTF {r['rtf']:.0f})")
    ratio = report["scaling"][1]["per_drone_tick_us"] / report["scaling"][0]["per_drone_tick_us"]
    report["scaling_ratio"] = ratio
    log(f"  per-drone cost n=100 / n=10: {ratio:.2f} (target <= 1.3)")

    short, long = (200, 2000) if quick else (1000, 15000)
    mem = memory_growth(replace(base, steps=long), short, long)
    report["memory"] = mem
    log(f"\nmemory: RSS {mem['rss_short_mb']:.0f} MB after {short} ticks, {mem['rss_long_mb']:.0f} MB after "
        f"{long}: growth {mem['growth_mb']:+.1f} MB (target within 50 MB)")

    large = measure_mission(replace(base, city="mixed", agents=250), 10 if quick else 50, warmup=5)
    report["large"] = large
    log(f"\n250 drones on mixed: runs at RTF {large['rtf']:.1f} ({large['per_drone_tick_us']:.1f} us/drone/tick)")
    return report


def add_parser(sub: argparse._SubParsersAction, formatter: Any) -> None:
    p = sub.add_parser("bench", formatter_class=formatter, help="measure mission cost against bare MuJoCo",
                       description="Benchmark the full mission (physics, control, planner, sensing, metrics) "
                                   "against bare mj_step on the same model, per stage; swarm scaling; "
                                   "memory over a long mission; a 250-drone mission.")
    p.add_argument("--quick", action="store_true", help="shorter runs (a smoke check, noisier numbers)")
    p.add_argument("--planners", default="ergodic",
                   help="comma-separated planners for the mission table ('all' for every one); "
                        "the first also flies the scaling, memory and 250-drone runs")
    p.add_argument("--json", default=None, help="also write the measurements to this JSON file")
    p.set_defaults(func=cmd_bench)


def cmd_bench(args: argparse.Namespace) -> int:
    if args.json is not None:  # before the work: a result that cannot be written is lost
        check_file(args.json, "--json")
    from planners import planner_names

    names = planner_names() if args.planners == "all" else [p.strip() for p in args.planners.split(",") if p.strip()]
    if not names:
        raise ConfigError("--planners", f"needs at least one planner ({', '.join(planner_names())} or 'all'), "
                                        f"got {args.planners!r}")
    for name in names:
        if name not in planner_names():
            raise ConfigError("--planners", f"unknown planner {name!r}; choose from {', '.join(planner_names())} or 'all'")
    report = run_benchmark(quick=args.quick, planners=names)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        write_atomic(args.json, json.dumps(report, indent=2))
    return 0
