"""Coverage task step cost against `Simulation.step()` for the same mission.

Both fly the very same mission (preset, team, seed, planner): once as `urbansim run` does,
`Simulation.step()` per tick with the planner inside the loop; once through the coverage
task, `env.step(policy(timestep))` per tick with the same planner as a `PlannerPolicy` (so
the trajectories, and the physics, sensing and planning costs, are the same; the
difference is the task: action checks, observations, coverage map, reward). Rounds
alternate the two and the median per-tick time of each is reported, with their ratio
(target: at most 1.2).

    .venv/bin/python benchmarks/bench_tasks.py [--preset tall-dense] [--agents 10] [--ticks 300] [--rounds 3]
"""

from __future__ import annotations

import argparse
import statistics
import time

from eval import tasks
from eval.mission import MissionConfig, build_mission

TARGET_RATIO = 1.2


def simulation_seconds(config: MissionConfig) -> float:
    """Mean wall seconds of one `Simulation.step()` over the mission."""
    sim = build_mission(config).simulation
    sim.reset()
    start = time.perf_counter()
    for _ in range(config.steps):
        sim.step()
    return (time.perf_counter() - start) / config.steps


def task_seconds(config: MissionConfig, map_shape: tuple[int, int]) -> tuple[float, float]:
    """Mean wall seconds per tick of `env.step(policy(ts))`, and of the policy (planner) alone."""
    fields = {k: v for k, v in config.to_dict().items() if k not in ("planner", "planner_options")}
    env = tasks.load("coverage", action="reference", map_shape=map_shape, **fields)
    policy = tasks.PlannerPolicy(env, config.planner)
    ts = env.reset()
    clock = time.perf_counter
    in_policy = 0.0
    start = clock()
    while not ts.last():
        t0 = clock()
        action = policy(ts)
        in_policy += clock() - t0
        ts = env.step(action)
    return (clock() - start) / config.steps, in_policy / config.steps


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="tall-dense")
    p.add_argument("--agents", type=int, default=10)
    p.add_argument("--ticks", type=int, default=300)
    p.add_argument("--points", type=int, default=10000)
    p.add_argument("--planner", default="ergodic")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--map", type=int, nargs=2, default=(9, 9), metavar=("ROWS", "COLS"))
    args = p.parse_args()
    config = MissionConfig(city=args.preset, agents=args.agents, steps=args.ticks, points=args.points,
                           planner=args.planner, seed=0)
    # warm-up: numba caches, the world's first compile
    simulation_seconds(config.replace(steps=20))
    task_seconds(config.replace(steps=20), tuple(args.map))
    sim_t, task_t, policy_t = [], [], []
    for _ in range(args.rounds):
        sim_t.append(simulation_seconds(config))
        t, pt = task_seconds(config, tuple(args.map))
        task_t.append(t)
        policy_t.append(pt)
    s, t, pt = statistics.median(sim_t), statistics.median(task_t), statistics.median(policy_t)
    ratio = t / s
    print(f"{args.preset}, {args.agents} drones, {args.planner}, {args.ticks} ticks x {args.rounds} rounds, "
          f"{args.points} points, coverage map {args.map[0]}x{args.map[1]}")
    print(f"Simulation.step()            {1e3 * s:8.3f} ms/tick")
    print(f"coverage env.step(policy())  {1e3 * t:8.3f} ms/tick  (policy {1e3 * pt:.3f}, task step {1e3 * (t - pt):.3f})")
    print(f"task overhead                {1e3 * (t - s):8.3f} ms/tick")
    print(f"ratio task / simulation      {ratio:8.3f}  (target <= {TARGET_RATIO}: {'met' if ratio <= TARGET_RATIO else 'NOT met'})")


if __name__ == "__main__":
    main()
