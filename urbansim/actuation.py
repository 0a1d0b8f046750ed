"""Rotor thrust to body wrench: motor lag, thrust limits, yaw reaction, air drag.

Thrust is applied as a world-frame wrench at each drone's centre of mass
(mjData.xfrc_applied) rather than through MuJoCo actuators, whose site transmission
costs grow with actuators x dofs; this path costs the same per drone at any swarm size.

The per-step kernel is compiled with numba: it runs once per physics step (250 Hz) and
numpy's per-call overhead on (n, 4) arrays would cost more than the physics itself.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from urbansim.vehicle import VehicleParams

AIR_DENSITY = 1.225  # kg/m^3, sea level


STATE_IMPULSE = 4   # columns of the packed per-drone state: thrust 0..3, impulse, park x y z
STATE_PARK = 5
CONST_DRAG = 3      # packed constants: alpha, max thrust, dt, drag x y z, rate damping, allocation
CONST_ROT_DRAG = 6
CONST_ALLOC = 9
CONST_BOX = 25      # world box x0 x1 y0 y1 z0 z1, then max speed squared

STATE_LIMIT = 1e8   # |qpos|, |qvel| beyond this (or not finite) is a diverged drone
FAULT_NONE = 0
FAULT_COMMAND = 1   # the controller's command was not finite
FAULT_STATE = 2     # the drone's own state was not finite
FAULT_OUTSIDE = 4   # left the world box
FAULT_SPEED = 5     # faster than any flight: diverged
# set by the simulation loop (urbansim.sim), not the kernel: its rotors are cut all the same
FAULT_GROUNDED = 6  # lying on the ground
FAULT_STUCK = 7     # pinned against a building
FAULT_TUMBLING = 8  # upside down or spinning out of control
FAULT_PHYSICS = 9   # MuJoCo found its accelerations not finite (bad qacc) and reset the world
MAX_SPEED = 60.0    # m/s


@numba.njit(cache=True, fastmath=False)
def _rotor_step(command, qpos, qvel, xfrc, state, const, fault):  # pragma: no cover - jitted
    # few arguments on purpose: numba's dispatch costs ~0.2 us per array, at 250 Hz
    n = command.shape[0]
    alpha = const[0]
    max_thrust = const[1]
    dt = const[2]
    for i in range(n):
        ok = fault[i] == FAULT_NONE
        if ok:
            for r in range(4):
                if not math.isfinite(command[i, r]):
                    fault[i] = FAULT_COMMAND
            # MuJoCo treats |value| > 1e10 as diverged too; stop well before it
            for r in range(7):
                if not abs(qpos[i, r]) < STATE_LIMIT:
                    fault[i] = FAULT_STATE
            for r in range(6):
                if not abs(qvel[i, r]) < STATE_LIMIT:
                    fault[i] = FAULT_STATE
            if fault[i] == FAULT_NONE:
                if not (const[CONST_BOX] <= qpos[i, 0] <= const[CONST_BOX + 1]
                        and const[CONST_BOX + 2] <= qpos[i, 1] <= const[CONST_BOX + 3]
                        and const[CONST_BOX + 4] <= qpos[i, 2] <= const[CONST_BOX + 5]):
                    fault[i] = FAULT_OUTSIDE
                elif qvel[i, 0] ** 2 + qvel[i, 1] ** 2 + qvel[i, 2] ** 2 > const[CONST_BOX + 6]:
                    fault[i] = FAULT_SPEED
            ok = fault[i] == FAULT_NONE
            if fault[i] == FAULT_STATE:
                # MuJoCo resets the whole world when any state is not finite: park this
                # drone, at rest, where nothing else flies, so the others fly on
                for r in range(3):
                    qpos[i, r] = state[i, STATE_PARK + r]
                qpos[i, 3] = 1.0
                for r in range(4, 7):
                    qpos[i, r] = 0.0
                for r in range(6):
                    qvel[i, r] = 0.0
        total = 0.0
        tx = 0.0
        ty = 0.0
        tz = 0.0
        for r in range(4):
            c = 0.0
            if ok:
                c = min(max(command[i, r], 0.0), max_thrust)
            f = state[i, r] + alpha * (c - state[i, r])
            if not ok:
                f = 0.0  # a failed drone's rotors are cut at once
            state[i, r] = f
            total += const[CONST_ALLOC + 0 + r] * f
            tx += const[CONST_ALLOC + 4 + r] * f
            ty += const[CONST_ALLOC + 8 + r] * f
            tz += const[CONST_ALLOC + 12 + r] * f
        state[i, STATE_IMPULSE] += total * dt
        if not ok:
            for k in range(6):
                xfrc[i, k] = 0.0
            continue
        w = qpos[i, 3]
        x = qpos[i, 4]
        y = qpos[i, 5]
        z = qpos[i, 6]
        norm = math.sqrt(w * w + x * x + y * y + z * z)
        w /= norm
        x /= norm
        y /= norm
        z /= norm
        # rotation matrix columns of body->world
        r00 = 1 - 2 * (y * y + z * z)
        r01 = 2 * (x * y - w * z)
        r02 = 2 * (x * z + w * y)
        r10 = 2 * (x * y + w * z)
        r11 = 1 - 2 * (x * x + z * z)
        r12 = 2 * (y * z - w * x)
        r20 = 2 * (x * z - w * y)
        r21 = 2 * (y * z + w * x)
        r22 = 1 - 2 * (x * x + y * y)
        # quadratic drag on the hull's three faces, in the body frame: v_b = R^T v
        vx = qvel[i, 0]
        vy = qvel[i, 1]
        vz = qvel[i, 2]
        bx = r00 * vx + r10 * vy + r20 * vz
        by = r01 * vx + r11 * vy + r21 * vz
        bz = r02 * vx + r12 * vy + r22 * vz
        fx = -const[CONST_DRAG + 0] * abs(bx) * bx
        fy = -const[CONST_DRAG + 1] * abs(by) * by
        fz = total - const[CONST_DRAG + 2] * abs(bz) * bz
        # body rates are already in the body frame (MuJoCo free joint)
        tx -= const[CONST_ROT_DRAG + 0] * qvel[i, 3]
        ty -= const[CONST_ROT_DRAG + 1] * qvel[i, 4]
        tz -= const[CONST_ROT_DRAG + 2] * qvel[i, 5]
        xfrc[i, 0] = r00 * fx + r01 * fy + r02 * fz
        xfrc[i, 1] = r10 * fx + r11 * fy + r12 * fz
        xfrc[i, 2] = r20 * fx + r21 * fy + r22 * fz
        xfrc[i, 3] = r00 * tx + r01 * ty + r02 * tz
        xfrc[i, 4] = r10 * tx + r11 * ty + r12 * tz
        xfrc[i, 5] = r20 * tx + r21 * ty + r22 * tz


class RotorBank:
    """The rotors of every drone: thrust state (n, 4) in N, lagging behind the commands.

    The same kernel adds the air's drag: quadratic on each face of the 1 x 1 x 0.3 m hull
    (the box model MuJoCo's inertia-box fluid option uses, here with the hull's real faces)
    and a linear damping of body rates. Computing it here, in the loop that already visits
    every drone, costs nothing measurable; MuJoCo's fluid pass cost ~10% of a step.

    `apply(command)` advances the motor lag by one physics step and writes the wrench;
    call it once before every `mj_step`. A drone whose command or state is not finite, that
    leaves `world_box` or flies faster than MAX_SPEED is marked failed (`fault` says why)
    and its rotors are cut for the rest of the run; one with a non-finite
    state is also parked at rest at its `park` position, since MuJoCo would otherwise
    reset the whole world at the next step.
    """

    def __init__(self, params: VehicleParams, n_agents: int, timestep: float,
                 qpos: np.ndarray, qvel: np.ndarray, xfrc: np.ndarray, park: np.ndarray,
                 world_box: tuple[float, ...] = (-np.inf, np.inf, -np.inf, np.inf, -np.inf, np.inf),
                 air_density: float = AIR_DENSITY) -> None:
        self.params = params
        self.timestep = timestep
        # exact discretisation of the first-order lag for a command held over one step
        self.alpha = 1.0 - math.exp(-timestep / params.motor_time_constant)
        self.max_thrust = params.max_rotor_thrust
        self.allocation = np.ascontiguousarray(params.allocation_matrix())
        # F = -0.5 rho Cd A |v| v per body axis; zero air density switches drag off
        self.drag = 0.5 * air_density * params.drag_coefficient * np.asarray(params.face_areas)
        self.rotational_drag = np.full(3, params.rotational_damping * (air_density > 0))
        self._const = np.concatenate([[self.alpha, self.max_thrust, timestep], self.drag,
                                      self.rotational_drag, self.allocation.ravel(), world_box,
                                      [MAX_SPEED ** 2]])
        assert len(self._const) == CONST_BOX + 7
        self._state = np.zeros((n_agents, STATE_PARK + 3))
        self._state[:, STATE_PARK:] = park  # (n, 3) where a diverged drone is put
        self.thrust = self._state[:, :4]  # (n, 4) view, N, current rotor thrusts
        self.impulse = self._state[:, STATE_IMPULSE]  # (n,) view, N s, integral of total thrust
        self.park = self._state[:, STATE_PARK:]  # (n, 3) view, m, where a diverged drone is put
        self.fault = np.zeros(n_agents, dtype=np.int8)  # FAULT_* code; non-zero: rotors cut for good
        self._qpos = qpos
        self._qvel = qvel
        self._xfrc = xfrc

    def reset(self, thrust: float = 0.0) -> None:
        self.thrust[:] = thrust
        self.fault[:] = FAULT_NONE
        self.impulse[:] = 0.0
        self._xfrc[:] = 0.0

    @property
    def failed(self) -> np.ndarray:
        """(n,) True for drones whose rotors are cut for good."""
        return self.fault != FAULT_NONE

    def apply(self, command: np.ndarray) -> None:
        _rotor_step(command, self._qpos, self._qvel, self._xfrc, self._state, self._const, self.fault)
