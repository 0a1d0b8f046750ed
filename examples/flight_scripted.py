"""Drive the flight task with a scripted policy, for each of its commands.

    python examples/flight_scripted.py [--manoeuvre circle] [--agents 2] [--duration 6]

Each command gets the simplest policy that flies the manoeuvre: the reference itself
(trajectory, position), the reference velocity plus a proportional pull toward the
reference position (velocity), level attitude at hover collective (attitude) and hover
thrust on every rotor (thrust). Prints the mean tracking score (the reward) per command.
"""

from __future__ import annotations

import argparse
from typing import Callable, Sequence

import numpy as np

from eval import tasks

POSITION_GAIN = 1.0  # 1/s, the velocity policy's pull toward the reference position


def policy_for(env, command: str) -> Callable:
    """A scripted policy for `command`: TimeStep -> action."""
    spec = env.action_spec()
    vehicle = env.task.simulation.world.vehicle
    n = spec.shape[0]

    def act(timestep) -> np.ndarray:
        obs = timestep.observation
        ref = obs["reference"]
        if command == "trajectory":
            action = ref.copy()
        elif command == "position":
            action = np.column_stack([ref[:, :3], ref[:, 9]])
        elif command == "velocity":
            v = ref[:, 3:6] + POSITION_GAIN * (ref[:, :3] - obs["position"])
            action = np.column_stack([v, ref[:, 9]])
        elif command == "attitude":
            action = np.column_stack([np.zeros((n, 2)), ref[:, 9], np.full(n, vehicle.weight)])
        else:
            action = np.full((n, 4), vehicle.hover_rotor_thrust)
        return np.clip(action, spec.minimum, spec.maximum)

    return act


def run(command: str, manoeuvre: str = "hover", agents: int = 1, duration: float | None = None) -> float:
    """Fly one episode of the flight task with `command`; the mean reward over its steps."""
    env = tasks.load("flight", command=command, manoeuvre=manoeuvre, agents=agents, duration=duration)
    policy = policy_for(env, command)
    timestep = env.reset()
    total, steps = 0.0, 0
    while not timestep.last():
        timestep = env.step(policy(timestep))
        total += timestep.reward
        steps += 1
    return total / steps


def main(argv: Sequence[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--manoeuvre", default="hover")
    parser.add_argument("--agents", type=int, default=1)
    parser.add_argument("--duration", type=float, default=None, help="s; default: the manoeuvre's")
    parser.add_argument("--commands", default=",".join(tasks.COMMANDS))
    args = parser.parse_args(argv)
    scores = {}
    for command in args.commands.split(","):
        scores[command] = run(command, args.manoeuvre, args.agents, args.duration)
        print(f"{command:<11} mean tracking score {scores[command]:.3f}")
    return scores


if __name__ == "__main__":
    main()
