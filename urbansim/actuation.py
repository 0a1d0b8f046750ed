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

from urbansim.disturbance import (BLOCK, GROUND_EFFECT_MIN_HEIGHT as GROUND_MIN, H_APEX, H_AREA, H_AXIS, H_BLOCK,
                                   H_CONE_TAN, H_CORE, H_CURSOR, H_DOWNWASH, H_ESTIMATE, H_FILTER, H_GROUND, H_MEAN,
                                   H_N, H_RHO, H_ROTOR_R, H_ROTOR_Z, H_SIGMA, H_WALK_DT, H_WIND, HEADER, NOISE_COLS,
                                   P_BIAS, P_COLS, P_DOWNWASH, P_TURB, P_WIND, WALK_COLS, AirModel, FRAME, FRAME_COLS,
                                   P_GUSTLESS)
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
MAX_SPEED = 60.0    # m/s


@numba.njit(cache=True, inline="always")
def _climb_ratio(x):  # pragma: no cover - jitted
    """T / T_c at still-air power in an axial inflow x = w / v_h: 1 / u, u^3 - x u^2 = 1."""
    u = 1.0 + x
    for _ in range(30):
        f = u * u * u - x * u * u - 1.0
        if abs(f) < 1e-15:
            break
        u = u - f / (3.0 * u * u - 2.0 * x * u)
    return 1.0 / u


@numba.njit(cache=True)
def _downwash(qpos, state, fault, air, pers):  # pragma: no cover - jitted
    """Thrust factor of every drone from the strongest wake above it (`urbansim.disturbance`)."""
    n = qpos.shape[0]
    two_rho_a = 2.0 * air[H_RHO] * air[H_AREA]
    tan_cone = air[H_CONE_TAN]
    apex = air[H_APEX]
    core = air[H_CORE]
    for i in range(n):
        pers[i, P_DOWNWASH] = 1.0
        if fault[i] != FAULT_NONE:
            continue
        w = 0.0
        for j in range(n):
            if j == i or fault[j] != FAULT_NONE:
                continue
            dz = qpos[j, 2] - qpos[i, 2]
            if dz <= 0.0:
                continue
            dx = qpos[j, 0] - qpos[i, 0]
            dy = qpos[j, 1] - qpos[i, 1]
            edge = apex + dz * tan_cone
            if dx * dx + dy * dy > edge * edge:
                continue
            tj = state[j, 0] + state[j, 1] + state[j, 2] + state[j, 3]
            wj = 2.0 * math.sqrt(max(tj, 0.0) / two_rho_a) * min(1.0, core / dz)
            w = max(w, wj)
        if w > 0.0:
            ti = state[i, 0] + state[i, 1] + state[i, 2] + state[i, 3]
            vh = math.sqrt(max(ti, 1e-9) / two_rho_a)
            pers[i, P_DOWNWASH] = _climb_ratio(w / vh)


@numba.njit(cache=True, fastmath=False)
def _rotor_step(command, qpos, qvel, xfrc, state, const, fault, air):  # pragma: no cover - jitted
    # few arguments on purpose: numba's dispatch costs ~0.2 us per array, at 250 Hz
    n = command.shape[0]
    alpha = const[0]
    max_thrust = const[1]
    dt = const[2]
    disturbed = air.shape[0] > 1
    wind_on = False
    estimate = False
    ground = False
    row = 0
    pers_off = 0
    eq_off = 0
    ev_off = 0
    noise_off = 0
    frame_off = 0
    walk_off = 0
    if disturbed:
        row = int(air[H_CURSOR])
        air[H_CURSOR] = row + 1
        block = int(air[H_BLOCK])
        pers_off = HEADER + 3 * block
        eq_off = pers_off + n * P_COLS
        ev_off = eq_off + 7 * n
        noise_off = ev_off + 6 * n
        frame_off = noise_off + block * n * NOISE_COLS
        walk_off = frame_off + (block // FRAME) * n * FRAME_COLS
        wind_on = air[H_WIND] > 0.0
        estimate = air[H_ESTIMATE] > 0.0
        ground = air[H_GROUND] > 0.0
        pers = air[pers_off:eq_off].reshape((n, P_COLS))
        if air[H_DOWNWASH] > 0.0:
            _downwash(qpos, state, fault, air, pers)
    else:
        pers = air[0:0].reshape((0, P_COLS))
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
        if estimate:
            _estimate(qpos, qvel, air, pers, i, ok, row, eq_off, ev_off, noise_off, frame_off, walk_off)
        total = 0.0
        for r in range(4):
            c = 0.0
            if ok:
                c = min(max(command[i, r], 0.0), max_thrust)
            f = state[i, r] + alpha * (c - state[i, r])
            if not ok:
                f = 0.0  # a failed drone's rotors are cut at once
            state[i, r] = f
            total += f
        # the impulse is the rotors' effort (what they were commanded to), not the air's answer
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
        total = 0.0
        tx = 0.0
        ty = 0.0
        tz = 0.0
        wash = 1.0
        if disturbed:
            wash = pers[i, P_DOWNWASH]
        for r in range(4):
            f = state[i, r]
            if disturbed:
                f = f * wash
                if ground:
                    # rotor hub height: rotor (x, y) from the allocation's torque rows
                    hub = (qpos[i, 2] - r20 * const[CONST_ALLOC + 8 + r] + r21 * const[CONST_ALLOC + 4 + r]
                           + r22 * air[H_ROTOR_Z])
                    rr = air[H_ROTOR_R]
                    hub = max(hub, GROUND_MIN * rr)
                    q = rr / (4.0 * hub)
                    f = f / (1.0 - q * q)
            total += const[CONST_ALLOC + 0 + r] * f
            tx += const[CONST_ALLOC + 4 + r] * f
            ty += const[CONST_ALLOC + 8 + r] * f
            tz += const[CONST_ALLOC + 12 + r] * f
        # quadratic drag on the hull's three faces, in the body frame, on the velocity
        # relative to the air: v_b = R^T (v - wind)
        vx = qvel[i, 0]
        vy = qvel[i, 1]
        vz = qvel[i, 2]
        if wind_on:
            wx, wy, wz = _wind(air, pers, i, row, frame_off, n)
            vx -= wx
            vy -= wy
            vz -= wz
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


@numba.njit(cache=True, inline="always")
def _wind(air, pers, i, row, frame_off, n):  # pragma: no cover - jitted
    """Drone i's wind now (mean + turbulence + gust); the Dryden filters advance once a frame."""
    if row % FRAME == 0:
        _turbulence(air, pers, i, frame_off + ((row // FRAME) * n + i) * FRAME_COLS)
    g = HEADER + 3 * row
    wx = pers[i, P_GUSTLESS] + air[g]
    wy = pers[i, P_GUSTLESS + 1] + air[g + 1]
    wz = pers[i, P_GUSTLESS + 2] + air[g + 2]
    pers[i, P_WIND] = wx
    pers[i, P_WIND + 1] = wy
    pers[i, P_WIND + 2] = wz
    return wx, wy, wz


@numba.njit(cache=True, inline="always")
def _turbulence(air, pers, i, base):  # pragma: no cover - jitted
    """One frame of drone i's Dryden filters; mean wind + turbulence into its P_GUSTLESS."""
    tu = tv = tw = 0.0
    for k in range(3):
        a = air[H_FILTER + 4 * k]
        b = air[H_FILTER + 4 * k + 1]
        x1 = pers[i, P_TURB + k]
        x2 = pers[i, P_TURB + 3 + k]
        n1 = a * x1 + b * air[base + k]
        n2 = a * x2 + (1.0 - a) * x1
        pers[i, P_TURB + k] = n1
        pers[i, P_TURB + 3 + k] = n2
        yk = air[H_FILTER + 4 * k + 2] * n1 + air[H_FILTER + 4 * k + 3] * n2
        if k == 0:
            tu = yk
        elif k == 1:
            tv = yk
        else:
            tw = yk
    ux = air[H_AXIS]
    uy = air[H_AXIS + 1]
    pers[i, P_GUSTLESS] = air[H_MEAN] + ux * tu - uy * tv
    pers[i, P_GUSTLESS + 1] = air[H_MEAN + 1] + uy * tu + ux * tv
    pers[i, P_GUSTLESS + 2] = air[H_MEAN + 2] + tw


@numba.njit(cache=True, inline="always")
def _estimate(qpos, qvel, air, pers, i, ok, row, eq_off, ev_off, noise_off, frame_off,
              walk_off):  # pragma: no cover - jitted
    """Drone i's state estimate from its true state now: truth + bias (random walk) + white
    noise; the controller reads it at the next step (one step of estimator latency)."""
    q0 = eq_off + 7 * i
    v0 = ev_off + 6 * i
    if not ok:
        for k in range(7):
            air[q0 + k] = qpos[i, k]
        for k in range(6):
            air[v0 + k] = qvel[i, k]
        return
    n = int(air[H_N])
    gyro = noise_off + (row * n + i) * NOISE_COLS
    base = frame_off + ((row // FRAME) * n + i) * FRAME_COLS + 3  # position 0-2, velocity 3-5, attitude 6-8
    share = air[H_WALK_DT]
    for k in range(12):
        pers[i, P_BIAS + k] += air[walk_off + WALK_COLS * i + k] * share
    sp = air[H_SIGMA]
    sv = air[H_SIGMA + 1]
    sa = air[H_SIGMA + 2]
    sr = air[H_SIGMA + 3]
    for k in range(3):
        air[q0 + k] = qpos[i, k] + pers[i, P_BIAS + k] + sp * air[base + k]
        air[v0 + k] = qvel[i, k] + pers[i, P_BIAS + 3 + k] + sv * air[base + 3 + k]
        air[v0 + 3 + k] = qvel[i, 3 + k] + pers[i, P_BIAS + 9 + k] + sr * air[gyro + k]
    # attitude: the truth turned by a small body-frame rotation d, q (x) (1, d / 2)
    dx = 0.5 * (pers[i, P_BIAS + 6] + sa * air[base + 6])
    dy = 0.5 * (pers[i, P_BIAS + 7] + sa * air[base + 7])
    dz = 0.5 * (pers[i, P_BIAS + 8] + sa * air[base + 8])
    w = qpos[i, 3]
    x = qpos[i, 4]
    y = qpos[i, 5]
    z = qpos[i, 6]
    ew = w - x * dx - y * dy - z * dz
    ex = x + w * dx + y * dz - z * dy
    ey = y + w * dy + z * dx - x * dz
    ez = z + w * dz + x * dy - y * dx
    nq = math.sqrt(ew * ew + ex * ex + ey * ey + ez * ez)
    air[q0 + 3] = ew / nq
    air[q0 + 4] = ex / nq
    air[q0 + 5] = ey / nq
    air[q0 + 6] = ez / nq


class RotorBank:
    """The rotors of every drone: thrust state (n, 4) in N, lagging behind the commands.

    With an `air` model (`urbansim.disturbance.AirModel`) the same kernel also blows the
    wind through the drag (on the air-relative velocity), scales each rotor's thrust for
    ground effect and downwash, and writes the noisy state estimate.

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
                 air_density: float = AIR_DENSITY, air: AirModel | None = None) -> None:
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
        self.fault = np.zeros(n_agents, dtype=np.int8)  # FAULT_* code; non-zero: rotors cut for good
        self._qpos = qpos
        self._qvel = qvel
        self._xfrc = xfrc
        # the air and the estimator (urbansim.disturbance): a one-word buffer switches them off
        self.air = air
        self._air = air.buffer if air is not None else np.zeros(1)
        if air is not None:
            self.apply = self._apply_air  # type: ignore[method-assign]

    def reset(self, thrust: float = 0.0) -> None:
        self.thrust[:] = thrust
        self.fault[:] = FAULT_NONE
        self.impulse[:] = 0.0
        self._xfrc[:] = 0.0
        if self.air is not None:
            self.air.reset(self._qpos, self._qvel)

    @property
    def failed(self) -> np.ndarray:
        """(n,) True for drones whose rotors are cut for good."""
        return self.fault != FAULT_NONE

    def apply(self, command: np.ndarray) -> None:
        _rotor_step(command, self._qpos, self._qvel, self._xfrc, self._state, self._const, self.fault, self._air)

    def _apply_air(self, command: np.ndarray) -> None:
        """`apply` with the air and the estimator on: a new block of noise every BLOCK steps."""
        air = self._air
        if air[0] >= BLOCK:
            self.air.refill()  # type: ignore[union-attr]
        _rotor_step(command, self._qpos, self._qvel, self._xfrc, self._state, self._const, self.fault, air)
