"""Drive the coverage task with each of the six planners as its scripted policy.

    python examples/coverage_planners.py [--city tall-dense] [--agents 4] [--steps 300]

Each planner is reset with the mission's spec, start positions and random stream and
picks every drone's next target each tick (`eval.tasks.PlannerPolicy`); the task's
"reference" action carries its whole target (position, velocity, heading), so the
episode is the mission `urbansim run --planner NAME` flies, metric for metric.
Prints the coverage reached and the summed reward (newly covered free ground, m^2).
"""

from __future__ import annotations

import argparse
from typing import Any, Sequence

from eval import tasks


def run(planner: str, **mission: Any) -> dict[str, Any]:
    """One episode with `planner` behind the task: final metrics and the summed reward."""
    env = tasks.load("coverage", action="reference", **mission)
    policy = tasks.PlannerPolicy(env, planner)
    timestep = env.reset()
    total = 0.0
    while not timestep.last():
        timestep = env.step(policy(timestep))
        total += timestep.reward
    return {"metrics": env.task.final_metrics(), "reward": total,
            "area_per_point": env.task.area_per_point}


def main(argv: Sequence[str] | None = None) -> dict[str, dict[str, Any]]:
    from planners import planner_names

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--city", default="tall-dense", help="a preset name or a city JSON file")
    parser.add_argument("--agents", type=int, default=4)
    parser.add_argument("--steps", type=int, default=300, help="ticks")
    parser.add_argument("--points", type=int, default=10000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--planners", default=",".join(planner_names()))
    args = parser.parse_args(argv)
    results = {}
    for planner in args.planners.split(","):
        r = results[planner] = run(planner, city=args.city, agents=args.agents, steps=args.steps,
                                   points=args.points, seed=args.seed)
        print(f"{planner:<17} coverage {r['metrics']['coverage_percent']:6.2f} %  "
              f"reward {r['reward']:9.1f} m^2")
    return results


if __name__ == "__main__":
    main()
