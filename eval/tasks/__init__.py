"""urbansim as dm-control environments, in the style of `dm_control.suite`.

    from eval import tasks
    env = tasks.load("coverage", city="tall-dense", agents=4, steps=100, seed=0)
    timestep = env.reset()
    while not timestep.last():
        timestep = env.step(policy(timestep))

Each environment is a `dm_control.rl.control.Environment` around a `SimulationPhysics`: a
`dm_control.mujoco.Physics` over the compiled world itself (named indexing:
`env.physics.named.data.xpos["drone0/quadrotor"]`), stepped one tick at a time by the
same `urbansim.sim.Simulation` loop `urbansim run` flies. `dm_control.viewer.launch(env)`
shows it where a display exists.

Tasks (`TASKS`, `task_names()`):
- "flight": drones following a tuner manoeuvre; action the rotor thrusts or a cascade
  command (eval/tasks/flight.py);
- "coverage": n drones covering a city; action each drone's next target (eval/tasks/coverage.py).
"""

from __future__ import annotations

from typing import Any, Callable

from dm_control.rl import control

from eval.tasks.base import ActionLayout, ActionPlanner, SimulationPhysics
from eval.tasks.coverage import CoverageTask, PlannerPolicy, coverage
from eval.tasks.flight import COMMANDS, FlightTask, flight, fly_in_task
from urbansim.registry import Registry

TASKS: Registry[Callable[..., control.Environment]] = Registry(kind="task", field="task")
TASKS.register("flight", flight)
TASKS.register("coverage", coverage)


def task_names() -> list[str]:
    """The registered task names."""
    return TASKS.names()


def load(task_name: str, **kwargs: Any) -> control.Environment:
    """The environment of task `task_name`, built with `kwargs` (see each task's builder)."""
    return TASKS.get(task_name)(**kwargs)


__all__ = ["ActionLayout", "ActionPlanner", "COMMANDS", "CoverageTask", "FlightTask", "PlannerPolicy",
           "SimulationPhysics", "TASKS", "coverage", "flight", "fly_in_task", "load", "task_names"]
