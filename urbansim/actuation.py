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

from urbansim.disturbance import (BLOCK, EST_COLS, FRAME, GROUND_EFFECT_MIN_HEIGHT as GROUND_MIN, H_APEX, H_AREA,
                                   H_AXIS, H_CONE_TAN, H_CORE, H_CURSOR, H_DOWNWASH, H_EST_NOISE, H_ESTIMATE, H_FILTER,
                                   H_GROUND, H_MEAN, H_PERS, H_RHO, H_ROTOR_R, H_ROTOR_XY, H_ROTOR_Z, H_SIGMA,
                                   H_TURB_NOISE, H_TURBULENT, H_WALK, H_WALK_DT, H_WIND, HEADER, P_BIAS, P_COLS,
                                   P_DOWNWASH, P_ERROR, P_FACTOR, P_TURB, P_TURN, P_WIND, WALK_COLS, AirModel)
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


@numba.njit(cache=True, fastmath=False)
def _rotor_step_air(command, qpos, qvel, xfrc, state, const, fault, air):  # pragma: no cover - jitted
    """`_rotor_step` in moving air on a noisy estimate (`urbansim.disturbance`): every FRAME
    steps the wind, the estimate's errors and the thrust factors are renewed for all drones
    (`_frame`); every step each drone's estimate is its truth plus the held errors, and its
    wrench takes the held wind and factors. Kept apart from `_rotor_step` so that still air
    runs the kernel it always ran; the fault checks and the wrench are written out in both
    because folding them into shared `inline="always"` helpers measured the still-air step
    1.11 -> 1.84 us at 14 drones (CPU time, best of 7 x 20000 calls), the outputs unchanged."""
    n = command.shape[0]
    row = int(air[H_CURSOR])
    air[H_CURSOR] = row + 1
    pers_off = int(air[H_PERS])
    eq_off = pers_off + n * P_COLS
    ev_off = eq_off + 7 * n
    pers = air[pers_off:eq_off].reshape((n, P_COLS))
    if row % FRAME == 0:
        _frame(qpos, state, fault, air, pers, row // FRAME)
    estimate = air[H_ESTIMATE] > 0.0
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
        if estimate:
            _estimate(qpos, qvel, air, pers, i, ok, eq_off + 7 * i, ev_off + 6 * i)
        impulse = 0.0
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
            impulse += f
            f *= pers[i, P_FACTOR + r]  # downwash and ground effect: the air's answer to the effort
            total += const[CONST_ALLOC + 0 + r] * f
            tx += const[CONST_ALLOC + 4 + r] * f
            ty += const[CONST_ALLOC + 8 + r] * f
            tz += const[CONST_ALLOC + 12 + r] * f
        state[i, STATE_IMPULSE] += impulse * dt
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
        # quadratic drag on the hull's three faces, in the body frame, on the velocity
        # relative to the air: v_b = R^T (v - wind)
        vx = qvel[i, 0] - pers[i, P_WIND]
        vy = qvel[i, 1] - pers[i, P_WIND + 1]
        vz = qvel[i, 2] - pers[i, P_WIND + 2]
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
def _estimate(qpos, qvel, air, pers, i, ok, q0, v0):  # pragma: no cover - jitted
    """Drone i's state estimate from its true state now plus the frame's held errors (bias +
    white noise); the controller reads it at the next step (one step of estimator latency).
    A failed drone's estimate is its truth."""
    if not ok:
        for k in range(7):
            air[q0 + k] = qpos[i, k]
        for k in range(6):
            air[v0 + k] = qvel[i, k]
        return
    for k in range(3):
        air[q0 + k] = qpos[i, k] + pers[i, P_ERROR + k]
        air[v0 + k] = qvel[i, k] + pers[i, P_ERROR + 3 + k]
        air[v0 + 3 + k] = qvel[i, 3 + k] + pers[i, P_ERROR + 6 + k]
    # attitude: the truth turned by the held unit body-frame error rotation, q (x) e
    w = qpos[i, 3]
    x = qpos[i, 4]
    y = qpos[i, 5]
    z = qpos[i, 6]
    ew = pers[i, P_TURN]
    ex = pers[i, P_TURN + 1]
    ey = pers[i, P_TURN + 2]
    ez = pers[i, P_TURN + 3]
    air[q0 + 3] = w * ew - x * ex - y * ey - z * ez
    air[q0 + 4] = w * ex + x * ew + y * ez - z * ey
    air[q0 + 5] = w * ey + y * ew + z * ex - x * ez
    air[q0 + 6] = w * ez + z * ew + x * ey - y * ex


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


@numba.njit(cache=True, inline="always")
def _dryden_advance(air, x, noise):  # pragma: no cover - jitted
    """One frame of the three Dryden filters: states x = (x1 u v w, x2 u v w) advanced in place
    on the noise at air[noise:noise + 3]; returns the turbulence (u, v, w), m/s."""
    tu = tv = tw = 0.0
    for k in range(3):
        a = air[H_FILTER + 4 * k]
        x1 = x[k]
        x2 = x[3 + k]
        n1 = a * x1 + air[H_FILTER + 4 * k + 1] * air[noise + k]
        n2 = a * x2 + (1.0 - a) * x1
        x[k] = n1
        x[3 + k] = n2
        yk = air[H_FILTER + 4 * k + 2] * n1 + air[H_FILTER + 4 * k + 3] * n2
        if k == 0:
            tu = yk
        elif k == 1:
            tv = yk
        else:
            tw = yk
    return tu, tv, tw


@numba.njit(cache=True, inline="always")
def _wind_vector(air, tu, tv, tw, gust):  # pragma: no cover - jitted
    """The world-frame wind: mean + turbulence (u along the mean wind, v its left normal) +
    the frame's gust at air[gust:gust + 3]."""
    ux = air[H_AXIS]
    uy = air[H_AXIS + 1]
    return (air[H_MEAN] + ux * tu - uy * tv + air[gust],
            air[H_MEAN + 1] + uy * tu + ux * tv + air[gust + 1],
            air[H_MEAN + 2] + tw + air[gust + 2])


@numba.njit(cache=True)
def _wind_ahead(fault, air, steps, out):  # pragma: no cover - jitted
    """The wind drone i will meet over the next `steps` physics steps, from the block's drawn
    noise, without changing anything: out[i] = (w_0 x y z, |w_0| + max |w| + sum |jumps|,
    sum |jumps|, max |w|), w_0 the wind held now and max |w| taken over w_0 too
    (`urbansim.clearance` bounds the motion with them)."""
    n = fault.shape[0]
    row0 = int(air[H_CURSOR])
    pers_off = int(air[H_PERS])
    pers = air[pers_off:pers_off + n * P_COLS].reshape((n, P_COLS))
    turbulent = air[H_TURBULENT] > 0.0
    windy = air[H_WIND] > 0.0
    x = np.empty(6)
    for i in range(n):
        wx = pers[i, P_WIND]
        wy = pers[i, P_WIND + 1]
        wz = pers[i, P_WIND + 2]
        out[i, 0] = wx
        out[i, 1] = wy
        out[i, 2] = wz
        first = math.sqrt(wx * wx + wy * wy + wz * wz)
        largest = first
        jumps = 0.0
        if windy and fault[i] == FAULT_NONE:   # a failed drone's wind is held
            for k in range(6):
                x[k] = pers[i, P_TURB + k]
            for row in range(row0, row0 + steps):
                if row % FRAME != 0:
                    continue
                frame = row // FRAME
                tu = tv = tw = 0.0
                if turbulent:
                    tu, tv, tw = _dryden_advance(air, x, int(air[H_TURB_NOISE]) + frame * n * 3 + 3 * i)
                nx, ny, nz = _wind_vector(air, tu, tv, tw, HEADER + 3 * frame)
                jumps += math.sqrt((nx - wx) ** 2 + (ny - wy) ** 2 + (nz - wz) ** 2)
                wx, wy, wz = nx, ny, nz
                largest = max(largest, math.sqrt(wx * wx + wy * wy + wz * wz))
        out[i, 3] = first + largest + jumps
        out[i, 4] = jumps
        out[i, 5] = largest


@numba.njit(cache=True)
def _frame(qpos, state, fault, air, pers, frame):  # pragma: no cover - jitted
    """Renew, for every flying drone, what is held over the next FRAME steps: the wind at it
    (mean + Dryden + gust), its estimate's errors (the biases walk on) and its rotors'
    thrust factors (downwash from the strongest wake above, ground effect per rotor)."""
    n = qpos.shape[0]
    turb_off = int(air[H_TURB_NOISE]) + frame * n * 3
    est_off = int(air[H_EST_NOISE]) + frame * n * EST_COLS
    walk_off = int(air[H_WALK])
    gust = HEADER + 3 * frame
    wind = air[H_WIND] > 0.0
    turbulent = air[H_TURBULENT] > 0.0
    estimate = air[H_ESTIMATE] > 0.0
    downwash = air[H_DOWNWASH] > 0.0
    ground = air[H_GROUND] > 0.0
    share = air[H_WALK_DT]
    two_rho_a = 2.0 * air[H_RHO] * air[H_AREA]
    for i in range(n):
        if fault[i] != FAULT_NONE:
            continue
        if wind:
            tu = tv = tw = 0.0
            if turbulent:
                tu, tv, tw = _dryden_advance(air, pers[i, P_TURB:P_TURB + 6], turb_off + 3 * i)
            pers[i, P_WIND], pers[i, P_WIND + 1], pers[i, P_WIND + 2] = _wind_vector(air, tu, tv, tw, gust)
        if estimate:
            base = est_off + EST_COLS * i  # position 0-2, velocity 3-5, attitude 6-8, rate 9-11
            for k in range(12):
                pers[i, P_BIAS + k] += air[walk_off + WALK_COLS * i + k] * share
            for k in range(3):
                pers[i, P_ERROR + k] = pers[i, P_BIAS + k] + air[H_SIGMA] * air[base + k]
                pers[i, P_ERROR + 3 + k] = pers[i, P_BIAS + 3 + k] + air[H_SIGMA + 1] * air[base + 3 + k]
                pers[i, P_ERROR + 6 + k] = pers[i, P_BIAS + 9 + k] + air[H_SIGMA + 3] * air[base + 9 + k]
            # the attitude error as a unit quaternion (1, d / 2) normalised, d the rotation vector
            dx = 0.5 * (pers[i, P_BIAS + 6] + air[H_SIGMA + 2] * air[base + 6])
            dy = 0.5 * (pers[i, P_BIAS + 7] + air[H_SIGMA + 2] * air[base + 7])
            dz = 0.5 * (pers[i, P_BIAS + 8] + air[H_SIGMA + 2] * air[base + 8])
            nq = math.sqrt(1.0 + dx * dx + dy * dy + dz * dz)
            pers[i, P_TURN] = 1.0 / nq
            pers[i, P_TURN + 1] = dx / nq
            pers[i, P_TURN + 2] = dy / nq
            pers[i, P_TURN + 3] = dz / nq
        if downwash or ground:
            wash = 1.0
            if downwash:
                wash = _downwash(qpos, state, fault, air, i, two_rho_a)
            pers[i, P_DOWNWASH] = wash
            for r in range(4):
                f = wash
                if ground:
                    f = f * _ground(qpos, air, i, r)
                pers[i, P_FACTOR + r] = f


@numba.njit(cache=True, inline="always")
def _downwash(qpos, state, fault, air, i, two_rho_a):  # pragma: no cover - jitted
    """Drone i's thrust factor from the strongest wake above it (`urbansim.disturbance`)."""
    n = qpos.shape[0]
    tan_cone = air[H_CONE_TAN]
    apex = air[H_APEX]
    core = air[H_CORE]
    w = 0.0
    for j in range(n):
        if j == i or fault[j] != FAULT_NONE:
            continue
        dz = qpos[j, 2] - qpos[i, 2]
        if not dz > 0.0:  # below, level, or not finite
            continue
        dx = qpos[j, 0] - qpos[i, 0]
        dy = qpos[j, 1] - qpos[i, 1]
        edge = apex + dz * tan_cone
        if not dx * dx + dy * dy <= edge * edge:
            continue
        tj = state[j, 0] + state[j, 1] + state[j, 2] + state[j, 3]
        wj = 2.0 * math.sqrt(max(tj, 0.0) / two_rho_a) * min(1.0, core / dz)
        w = max(w, wj)
    if w > 0.0:
        ti = state[i, 0] + state[i, 1] + state[i, 2] + state[i, 3]
        vh = math.sqrt(max(ti, 1e-9) / two_rho_a)
        return _climb_ratio(w / vh)
    return 1.0


@numba.njit(cache=True, inline="always")
def _ground(qpos, air, i, r):  # pragma: no cover - jitted
    """Rotor r of drone i: T_IGE / T_OGE at its hub's height (Cheeseman-Bennett)."""
    w = qpos[i, 3]
    x = qpos[i, 4]
    y = qpos[i, 5]
    z = qpos[i, 6]
    norm2 = w * w + x * x + y * y + z * z
    r20 = 2 * (x * z - w * y) / norm2
    r21 = 2 * (y * z + w * x) / norm2
    r22 = 1 - 2 * (x * x + y * y) / norm2
    # the rotor's body (x, y) from the allocation's torque rows: tau_x = y f, tau_y = -x f
    const_x = air[H_ROTOR_XY + 2 * r]
    const_y = air[H_ROTOR_XY + 2 * r + 1]
    hub = qpos[i, 2] + r20 * const_x + r21 * const_y + r22 * air[H_ROTOR_Z]
    rr = air[H_ROTOR_R]
    hub = max(hub, GROUND_MIN * rr)
    q = rr / (4.0 * hub)
    return 1.0 / (1.0 - q * q)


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
        self._wind_ahead = np.zeros((n_agents, 6))
        self._state = np.zeros((n_agents, STATE_PARK + 3))
        self._state[:, STATE_PARK:] = park  # (n, 3) where a diverged drone is put
        self.thrust = self._state[:, :4]  # (n, 4) view, N, current rotor thrusts
        self.impulse = self._state[:, STATE_IMPULSE]  # (n,) view, N s, integral of total thrust
        self.park = self._state[:, STATE_PARK:]  # (n, 3) view, m, where a diverged drone is put
        self.fault = np.zeros(n_agents, dtype=np.int8)  # FAULT_* code; non-zero: rotors cut for good
        self._qpos = qpos
        self._qvel = qvel
        self._xfrc = xfrc
        # the air and the estimator (urbansim.disturbance) run in their own kernel, so still air
        # pays nothing for them
        self.air = air
        if air is not None:
            self._air = air.buffer
            self.apply = self._apply_air  # type: ignore[method-assign]

    @property
    def kernel_arguments(self) -> tuple:
        """What the rotor kernels take after the command, for `urbansim.stepping`: qpos,
        qvel, xfrc, thrust state, constants, faults, the air's buffer (a placeholder in
        still air) and whether the air is on."""
        buffer = self._air if self.air is not None else np.zeros(1)
        return (self._qpos, self._qvel, self._xfrc, self._state, self._const, self.fault, buffer,
                self.air is not None)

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
        _rotor_step(command, self._qpos, self._qvel, self._xfrc, self._state, self._const, self.fault)

    def wind_ahead(self, steps: int) -> np.ndarray | None:
        """(n, 6): for each drone the wind it holds now w_0 (x y z, m/s), then |w_0| + max |w|
        + the summed |jumps| of the wind it will meet over the next `steps` physics steps,
        those summed |jumps| alone, and max |w| alone (w_0 included), read from the noise
        already drawn; None where those steps
        run past the drawn block. Still air: zeros. The array is reused by the next call."""
        out = self._wind_ahead
        if self.air is None:
            return out
        air = self._air
        if air[H_CURSOR] >= BLOCK:
            self.air.refill()   # what the next step would do first: the same draws, in the same order
        if air[H_CURSOR] + steps > BLOCK:
            return None
        _wind_ahead(self.fault, air, steps, out)
        return out

    @property
    def drag_per_mass(self) -> float:
        """1/m: the hull's largest face drag constant over the mass, bounding the drag's
        acceleration by drag_per_mass |v - w|^2."""
        return float(np.max(self.drag)) / self.params.mass

    def _apply_air(self, command: np.ndarray) -> None:
        """`apply` with the air and the estimator on: a new block of noise every BLOCK steps."""
        air = self._air
        if air[0] >= BLOCK:
            self.air.refill()  # type: ignore[union-attr]
        _rotor_step_air(command, self._qpos, self._qvel, self._xfrc, self._state, self._const, self.fault, air)
