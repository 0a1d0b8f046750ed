"""Watch a task in dm_control's viewer (needs a display).

    python examples/view_task.py coverage [--planner ergodic]
    python examples/view_task.py flight [--manoeuvre circle]

The coverage task is flown by a planner (`eval.tasks.PlannerPolicy`), the flight task by
its own reference as the trajectory command.
"""

from __future__ import annotations

import argparse
from typing import Sequence


def main(argv: Sequence[str] | None = None) -> None:
    from dm_control import viewer

    from eval import tasks

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("task", choices=tasks.task_names())
    parser.add_argument("--planner", default="ergodic")
    parser.add_argument("--manoeuvre", default="circle")
    parser.add_argument("--city", default="tall-dense")
    parser.add_argument("--agents", type=int, default=4)
    args = parser.parse_args(argv)
    if args.task == "coverage":
        env = tasks.load("coverage", action="reference", city=args.city, agents=args.agents, steps=3000)
        # a PlannerPolicy resets its planner on every FIRST TimeStep the viewer hands it
        viewer.launch(env, policy=tasks.PlannerPolicy(env, args.planner))
    else:
        env = tasks.load("flight", command="trajectory", manoeuvre=args.manoeuvre)
        viewer.launch(env, policy=lambda timestep: timestep.observation["reference"])


if __name__ == "__main__":
    main()
