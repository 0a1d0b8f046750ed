"""Soak and load: long missions without a failure or a leak, and the largest swarm.

Soak: every registered planner on every preset, 25 drones, 15000 ticks (25 simulated
minutes) each, flown through `eval.mission` exactly as `urbansim run` flies them (metrics,
sensing, separation; no output files). Each mission must end with no failed drone, and the
process's resident memory must grow by less than 50 MB from the end of its first
`--warmup` ticks to its last tick (what a leak per tick would show; the time series, one
row per 10 ticks, is the only thing meant to grow). Load: one mission of 250 drones on
`mixed`, its ticks per second and its failures.

    .venv/bin/python benchmarks/soak.py                                  # the full soak (hours)
    .venv/bin/python benchmarks/soak.py --planners ergodic,voronoi --presets mixed --ticks 3000 \\
        --big-ticks 300                                                  # a short one

Exit code 0 when every mission passed, 1 otherwise.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import sys
import time
from pathlib import Path

MAX_GROWTH_MB = 50.0


def rss_mb() -> float:
    """The process's resident memory now, MB (from /proc; the peak from getrusage elsewhere)."""
    try:
        pages = int(Path("/proc/self/statm").read_text().split()[1])
        return pages * os.sysconf("SC_PAGE_SIZE") / 2 ** 20
    except OSError:
        import resource
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def fly(planner: str, city: str, agents: int, ticks: int, warmup: int, seed: int = 0) -> dict:
    """One mission to its last tick; its failures, memory growth and speed."""
    from eval.mission import MissionConfig, build_mission, final_metrics

    config = MissionConfig(planner=planner, city=city, agents=agents, steps=ticks, seed=seed).validate()
    mission = build_mission(config)
    sim = mission.simulation
    sim.reset()
    warmup = min(warmup, ticks - 1)
    for k in range(warmup):
        sim.step()
    gc.collect()
    before = rss_mb()
    start = time.perf_counter()
    for k in range(warmup, ticks):
        sim.step(last=k == ticks - 1)
    wall = time.perf_counter() - start
    gc.collect()
    after = rss_mb()
    metrics = final_metrics(mission)
    return {"planner": planner, "city": city, "agents": agents, "ticks": ticks,
            "failures": metrics["failures"], "mujoco_warnings": dict(sim.warnings),
            "coverage_percent": metrics["coverage_percent"],
            "building_contacts": metrics["building_contacts"], "agent_contacts": metrics["agent_contacts"],
            "ground_contacts": metrics["ground_contacts"],
            "rss_before_mb": before, "rss_after_mb": after, "rss_growth_mb": after - before,
            "ticks_per_s": (ticks - warmup) / wall if wall > 0 else float("inf"),
            "real_time_factor": (ticks - warmup) * config.tick / wall if wall > 0 else float("inf")}


def _names(text: str, known: list[str], what: str) -> list[str]:
    names = [s.strip() for s in text.split(",") if s.strip()] if text != "all" else list(known)
    bad = [n for n in names if n not in known]
    if not names or bad:
        raise SystemExit(f"soak: --{what}: unknown {bad or 'empty list'}; known: {', '.join(known)}")
    return names


def main(argv: list[str] | None = None) -> int:
    from planners import known_names
    from urbansim.citygen import PRESETS

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--planners", default="all", help="comma separated, or all")
    p.add_argument("--presets", default="all", help="comma separated, or all")
    p.add_argument("--agents", type=int, default=25)
    p.add_argument("--ticks", type=int, default=15000)
    p.add_argument("--warmup", type=int, default=300, help="ticks before the memory baseline")
    p.add_argument("--big-agents", type=int, default=250, help="drones of the load mission (0: none)")
    p.add_argument("--big-city", default="mixed")
    p.add_argument("--big-ticks", type=int, default=3000)
    p.add_argument("--json", default=None, help="write every mission's figures here")
    args = p.parse_args(argv)
    planners = _names(args.planners, list(known_names()), "planners")
    presets = _names(args.presets, list(PRESETS.names()), "presets")

    results = []
    ok = True
    print(f"soak: {len(planners)} planners x {len(presets)} presets, {args.agents} drones, {args.ticks} ticks each; "
          f"memory growth limit {MAX_GROWTH_MB:g} MB", flush=True)
    for city in presets:
        for planner in planners:
            r = fly(planner, city, args.agents, args.ticks, args.warmup)
            passed = not r["failures"] and r["rss_growth_mb"] < MAX_GROWTH_MB
            ok &= passed
            results.append({**r, "passed": passed})
            print(f"  {city:<13}{planner:<18}{'pass' if passed else 'FAIL'}  failed {len(r['failures'])}  "
                  f"rss {r['rss_before_mb']:.0f} -> {r['rss_after_mb']:.0f} MB ({r['rss_growth_mb']:+.1f})  "
                  f"{r['ticks_per_s']:.0f} ticks/s ({r['real_time_factor']:.0f}x real time)  "
                  f"coverage {r['coverage_percent']:.1f}%  contacts b/a/g {r['building_contacts']}/"
                  f"{r['agent_contacts']}/{r['ground_contacts']}", flush=True)
            for f in r["failures"][:5]:
                print(f"      drone {f['agent']} at {f['time']:.1f} s: {f['reason']}")
    if args.big_agents > 0:
        r = fly("ergodic", args.big_city, args.big_agents, args.big_ticks, min(args.warmup, args.big_ticks // 10))
        results.append({**r, "passed": not r["failures"], "load": True})
        ok &= not r["failures"]
        print(f"load: {args.big_agents} drones on {args.big_city}, {args.big_ticks} ticks: "
              f"{r['ticks_per_s']:.1f} ticks/s ({r['real_time_factor']:.2f}x real time), failed {len(r['failures'])}, "
              f"rss {r['rss_after_mb']:.0f} MB ({r['rss_growth_mb']:+.1f}), coverage {r['coverage_percent']:.1f}%",
              flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    print("soak: " + ("every mission passed" if ok else "FAILED"))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    raise SystemExit(main())
