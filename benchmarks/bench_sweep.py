"""What a sweep costs: throughput of 1 vs 2 workers, a worker's memory over many runs, and
where a paper-length run spends its time (so the full grid can be estimated).

    python benchmarks/bench_sweep.py throughput [--experiment experiments/quick.toml]
    python benchmarks/bench_sweep.py memory [--runs 200]
    python benchmarks/bench_sweep.py profile [--agents 14 --steps 15000]
    python benchmarks/bench_sweep.py estimate [--steps 1500]

All ratios are measured in one sitting on one machine; nothing here is a pass/fail test.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import os
import pstats
import tempfile
import threading
import time
from pathlib import Path

from eval.experiments.spec import build_experiment, load_experiment
from eval.experiments.sweep import run_sweep

ROOT = Path(__file__).resolve().parent.parent
PLANNERS = ["lawnmower", "ergodic", "biased-ergodic", "avoiding-ergodic", "voronoi", "rectangular"]
CITIES = ["tall-dense", "tall-sparse", "short-dense", "short-sparse", "mixed"]


def throughput(experiment_path: str) -> None:
    """The same grid on 1 and on 2 worker processes, each from a cold cluster, in one sitting."""
    experiment = load_experiment(experiment_path)
    n = len(experiment.runs)
    rates = {}
    for workers in (1, 2):
        with tempfile.TemporaryDirectory() as out:
            start = time.perf_counter()
            summary = run_sweep(experiment, out, workers=workers, progress=False)
            wall = time.perf_counter() - start
        assert summary.ran == n and not summary.failed, summary.lines()
        rates[workers] = 60.0 * n / wall
        print(f"{workers} worker(s): {n} runs in {wall:.1f} s wall (cluster start included): "
              f"{rates[workers]:.1f} runs/min")
    print(f"throughput 2 workers / 1 worker: {rates[2] / rates[1]:.2f}x  (target >= 1.8x; cores: {os.cpu_count()})")


def memory(runs: int) -> None:
    """One worker flies `runs` short missions; its resident memory is sampled all along."""
    import psutil
    from distributed import Client, LocalCluster

    trials = -(-runs // (len(PLANNERS) * len(CITIES)))
    experiment = build_experiment({"cities": CITIES, "planners": PLANNERS, "agents": [5], "trials": trials,
                                   "steps": 100, "set": {"points": 2000}}, base_dir=ROOT)
    samples: list[tuple[int, float]] = []
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster, Client(cluster) as client, \
            tempfile.TemporaryDirectory() as out:
        stop = threading.Event()

        def sample() -> None:
            while not stop.is_set():
                rss = next(iter(client.run(lambda: psutil.Process().memory_info().rss).values()))
                done = len([p for p in (Path(out) / "runs").glob("*") if not p.name.startswith(".")]) \
                    if (Path(out) / "runs").is_dir() else 0
                samples.append((done, rss / 2**20))
                time.sleep(0.5)

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        summary = run_sweep(experiment, out, scheduler=cluster.scheduler_address, progress=False)
        stop.set()
        sampler.join()
    total = summary.ran
    early = [m for d, m in samples if 0.1 * total <= d <= 0.2 * total] or [samples[0][1]]
    late = [m for d, m in samples if d >= 0.9 * total] or [samples[-1][1]]
    print(f"one worker, {total} runs: RSS {min(m for _, m in samples):.0f}-{max(m for _, m in samples):.0f} MiB; "
          f"mean over runs 10-20%: {sum(early) / len(early):.0f} MiB, over the last 10%: "
          f"{sum(late) / len(late):.0f} MiB (growth {sum(late) / len(late) - sum(early) / len(early):+.0f} MiB)")


def profile(agents: int, steps: int, planner: str, city: str) -> None:
    """One run as a sweep worker flies it: build, the tick loop by stage, and cProfile's top entries."""
    from eval.mission import MissionConfig, build_mission, run_mission

    t0 = time.perf_counter()
    run_mission(MissionConfig(city=city, planner=planner, agents=2, steps=5, points=500))
    warm = time.perf_counter() - t0
    config = MissionConfig(city=city, planner=planner, agents=agents, steps=steps, points=10000, log_every=50)
    t0 = time.perf_counter()
    build_mission(config)
    build = time.perf_counter() - t0
    t0 = time.perf_counter()
    result = run_mission(config, profile=True)
    total = time.perf_counter() - t0
    stages = result.stage_times or {}
    print(f"first mission in a fresh process (imports, numba cache loads): {warm:.2f} s")
    print(f"{planner} x {agents} on {city}, {steps} ticks: {total:.2f} s wall, of which building the "
          f"mission {build:.3f} s; loop {result.wall_time:.2f} s")
    for name, seconds in sorted(stages.items(), key=lambda kv: -kv[1]):
        print(f"  {name:<10}{seconds:8.2f} s  {100 * seconds / max(result.wall_time, 1e-9):5.1f} %")
    profiler = cProfile.Profile()
    short = MissionConfig(city=city, planner=planner, agents=agents, steps=min(steps, 2000), points=10000,
                          log_every=50)
    profiler.enable()
    run_mission(short)
    profiler.disable()
    text = io.StringIO()
    pstats.Stats(profiler, stream=text).sort_stats("tottime").print_stats(14)
    print(f"cProfile of {short.steps} ticks, by own time:")
    print("\n".join(line for line in text.getvalue().splitlines()[6:] if line.strip()))


def estimate(steps: int, full: float | None) -> None:
    """Seconds per run against n for every planner (a 2-tick run's setup plus the ticks of a
    `steps`-tick run scaled to 15000), and the grid."""
    from eval.mission import MissionConfig, run_mission

    run_mission(MissionConfig(agents=2, steps=5, points=500))
    teams = (2, 14, 25)
    per = {}
    for planner in PLANNERS:
        for n in teams:
            times = []
            for city in ("tall-dense", "mixed"):
                # a run is its setup (world, points, the planner's plan) and its ticks: only the
                # ticks scale with the run's length
                cost = {}
                for ticks in (2, steps):
                    t0 = time.perf_counter()
                    run_mission(MissionConfig(city=city, planner=planner, agents=n, steps=ticks, points=10000,
                                              log_every=50))
                    cost[ticks] = time.perf_counter() - t0
                times.append(cost[2] + (cost[steps] - cost[2]) * (15000 - 2) / (steps - 2))
            per[(planner, n)] = sum(times) / len(times)
        print(f"{planner:<18}" + "".join(f"  n={n}: {per[(planner, n)]:6.1f} s" for n in teams))
    # piecewise linear in n between the measured sizes, summed over the grid's n = 2..25
    def at(planner: str, n: int) -> float:
        lo, hi = (2, 14) if n <= 14 else (14, 25)
        w = (n - lo) / (hi - lo)
        return (1 - w) * per[(planner, lo)] + w * per[(planner, hi)]

    cpu = sum(at(p, n) for p in PLANNERS for n in range(2, 26)) * len(CITIES) * 3
    print(f"grid estimate (2160 runs, 15000 ticks, setup + the ticks of {steps}-tick runs scaled): "
          f"{cpu / 3600:.2f} CPU-h, {cpu / 2 / 3600:.2f} h on 2 cores at 2x")
    if full:
        scale = full / per[("ergodic", 14)]
        print(f"a measured 15000-tick ergodic n=14 run took {full:.1f} s: x{scale:.2f} the scaled estimate, "
              f"grid {cpu * scale / 2 / 3600:.2f} h on 2 cores")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="what", required=True)
    p = sub.add_parser("throughput")
    p.add_argument("--experiment", default=str(ROOT / "experiments" / "quick.toml"))
    p = sub.add_parser("memory")
    p.add_argument("--runs", type=int, default=200)
    p = sub.add_parser("profile")
    p.add_argument("--agents", type=int, default=14)
    p.add_argument("--steps", type=int, default=15000)
    p.add_argument("--planner", default="ergodic")
    p.add_argument("--city", default="tall-dense")
    p = sub.add_parser("estimate")
    p.add_argument("--steps", type=int, default=1500)
    p.add_argument("--full", type=float, default=None, help="seconds a 15000-tick ergodic n=14 run took")
    args = parser.parse_args()
    if args.what == "throughput":
        throughput(args.experiment)
    elif args.what == "memory":
        memory(args.runs)
    elif args.what == "profile":
        profile(args.agents, args.steps, args.planner, args.city)
    else:
        estimate(args.steps, args.full)


if __name__ == "__main__":
    main()
