"""The batched cascade flight controller: position -> velocity -> attitude -> rate -> mixer.

One `CascadeController` flies the whole swarm. Its state is two preallocated arrays made
in `reset` (a parameter vector and an (n, S_SIZE) per-drone state table) and the loops run
in one numba kernel per physics step, over all drones, with no per-drone Python.

Why numba: `step()` runs before every physics step (250 Hz). Written in numpy, each of the
cascade's ~100 small operations on (n, 3) arrays would pay ~1 us of per-call overhead,
some 100 us per step, five times the cost of `mj_step` for 25 drones. Compiled, the whole
cascade for 25 drones costs a few microseconds, most of it the call itself. The same math
is written plainly, one drone at a time, in `controllers.reference`, and a test holds the
two to 1e-9.

Targets: each `set_targets` call is a sample of a reference trajectory (position,
velocity, acceleration at the moment of the call). Until the next call the controller
follows p + v t + a t^2 / 2 for up to `target_horizon` s, then holds where that leads; a
target without velocity is simply a point to go to and hold. So a planner ticking at 10 Hz
can hand over a moving reference without a 10 Hz sawtooth in the position error.

Loops and rates (`CascadeController.schedule()` reports them for the bound world):
- outer, every `outer_hz` (default 50 Hz): position P shaped into a correction velocity
  toward the target, v = min(Kp |e|, v_brake(|e|), u_max), where v_brake is the highest
  speed from which braking at `*_acc`, reached at `*_jerk`, still stops on the target;
  that correction is followed jerk-limited and its acceleration fed forward (a PX4-like
  trajectory shaping); plus the reference velocity and acceleration; velocity PID; then
  the thrust vector with vertical priority and the tilt limit, then the attitude setpoint
  (body z along the thrust, yaw from the target) and the collective thrust.
- inner, every `inner_hz` (default 250 Hz, every physics step): quaternion attitude error
  with reduced (roll/pitch first) attitude and yaw weight as in PX4, P to a rate setpoint;
  body-rate PID times the inertia plus the gyroscopic term omega x J omega; mixer.
Between inner updates the last command is held.

Saturation and anti-windup: speed, climb and descent rates, tilt, collective thrust and
body rates are clamped; the velocity integrators stop integrating in the direction of a
thrust or tilt saturation, the rate integrators in the direction of a mixer saturation
reported by the previous mixer run; all integrators are clamped.

Mixer priorities: collective thrust and roll/pitch first (roll/pitch torque is scaled
down only if no collective can fit it; the collective is shifted only as far as needed to
fit roll/pitch), yaw last (scaled down to what fits around the others).

Faults: a drone whose qpos or qvel is not finite gets NaN commands (the rotor bank then
marks it failed and cuts it) and its loop state is left untouched; every other drone's
command is computed from its own row only, so one drone's NaN never reaches the others.
Non-finite targets are replaced by a hold at the drone's current position and counted.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numba
import numpy as np

from controllers.gains import ControllerGains, load_gains
from urbansim.protocols import Targets
from urbansim.vehicle import GRAVITY, VehicleParams

# -- per-drone modes --------------------------------------------------------------------------
MODE_TRACK = 0.0   # follow the planner's targets
MODE_HOVER = 1.0   # hold the position and yaw captured by hover()
MODE_LAND = 2.0    # descend at land_speed over the captured x, y; rotors cut near the ground
MODE_OFF = 3.0     # rotors cut (landed)
MODE_NAMES = {MODE_TRACK: "track", MODE_HOVER: "hover", MODE_LAND: "land", MODE_OFF: "off"}

# -- per-drone state table: column layout ----------------------------------------------------
T_POS = 0       # 3  target position, m
T_VEL = 3       # 3  target velocity feed-forward, m/s
T_ACC = 6       # 3  target acceleration feed-forward, m/s^2
T_YAW = 9       # 1  target yaw, rad
H_POS = 10      # 3  hold position (hover / land), m
H_YAW = 13      # 1  hold yaw, rad
MODE = 14       # 1  one of MODE_*
VEL_INT = 15    # 3  velocity integrators, m/s^2
VEL_PREV = 18   # 3  velocity at the last outer update (for D), m/s
RATE_INT = 21   # 3  body-rate integrators, rad/s^2
RATE_PREV = 24  # 3  body rates at the last inner update (for D), rad/s
Q_SP = 27       # 4  attitude setpoint (w, x, y, z)
THRUST_SP = 31  # 1  collective thrust setpoint, N
SAT = 32        # 3  last mixer saturation per torque axis: +1 / -1 the sign cut, 0 none
CORR = 35       # 3  shaped correction velocity of the position loop, m/s
CORR_ACC = 38   # 3  its acceleration (fed forward), m/s^2
T_AGE = 41      # 1  time since set_targets at the coming outer update, s
S_SIZE = 42

# -- parameter vector layout -----------------------------------------------------------------
P_XY_P = 0
P_Z_P = 1
P_XY_ACC = 2
P_Z_ACC = 3
P_XY_VEL_P = 4
P_XY_VEL_I = 5
P_XY_VEL_D = 6
P_Z_VEL_P = 7
P_Z_VEL_I = 8
P_Z_VEL_D = 9
P_ATT_P = 10       # 3 roll, pitch, yaw
P_YAW_W = 13
P_RATE_P = 14      # 3
P_RATE_I = 17      # 3
P_RATE_D = 20      # 3
P_U_MAX = 23
P_XY_VEL_MAX = 24
P_CLIMB = 25
P_DESCENT = 26
P_TAN_TILT = 27
P_RATE_MAX = 28    # 3 rad/s
P_F_MIN = 31       # specific collective thrust floor, m/s^2
P_F_MAX = 32       # specific collective thrust ceiling, m/s^2
P_XY_INT_LIM = 33
P_Z_INT_LIM = 34
P_RATE_INT_LIM = 35  # 3
P_LAND_SPEED = 38
P_LAND_CUT = 39
P_MASS = 40
P_J = 41           # 3 principal inertia, kg m^2
P_G = 44
P_ROTOR_MAX = 45   # per-rotor thrust limit, N
P_DT_OUT = 46
P_DT_IN = 47
P_DIV_OUT = 48
P_DIV_IN = 49
P_AINV = 50        # 16, inverse allocation row-major: rotor thrusts from [T, tx, ty, tz]
P_XY_JERK = 66
P_Z_JERK = 67
P_HORIZON = 68     # s, longest a target is propagated along its velocity and acceleration
P_SIZE = 69


def pack_params(gains: ControllerGains, vehicle: VehicleParams, timestep: float) -> np.ndarray:
    """The parameter vector the kernel reads, derived once per reset."""
    g = gains.validate()
    div_out, div_in = g.divisors(timestep)
    p = np.zeros(P_SIZE)
    p[P_XY_P], p[P_Z_P], p[P_XY_ACC], p[P_Z_ACC] = g.xy_p, g.z_p, g.xy_acc, g.z_acc
    p[P_XY_JERK], p[P_Z_JERK] = g.xy_jerk, g.z_jerk
    p[P_HORIZON] = g.target_horizon
    p[P_XY_VEL_P], p[P_XY_VEL_I], p[P_XY_VEL_D] = g.xy_vel_p, g.xy_vel_i, g.xy_vel_d
    p[P_Z_VEL_P], p[P_Z_VEL_I], p[P_Z_VEL_D] = g.z_vel_p, g.z_vel_i, g.z_vel_d
    p[P_ATT_P:P_ATT_P + 3] = g.roll_p, g.pitch_p, g.yaw_p
    p[P_YAW_W] = g.yaw_weight
    p[P_RATE_P:P_RATE_P + 3] = g.rollrate_p, g.pitchrate_p, g.yawrate_p
    p[P_RATE_I:P_RATE_I + 3] = g.rollrate_i, g.pitchrate_i, g.yawrate_i
    p[P_RATE_D:P_RATE_D + 3] = g.rollrate_d, g.pitchrate_d, g.yawrate_d
    p[P_U_MAX], p[P_XY_VEL_MAX] = g.u_max, g.xy_vel_max
    p[P_CLIMB], p[P_DESCENT] = g.climb_rate, g.descent_rate
    p[P_TAN_TILT] = math.tan(math.radians(g.max_tilt_deg))
    p[P_RATE_MAX:P_RATE_MAX + 3] = np.radians([g.max_roll_rate_deg, g.max_pitch_rate_deg, g.max_yaw_rate_deg])
    max_specific = 4.0 * vehicle.max_rotor_thrust / vehicle.mass
    p[P_F_MIN], p[P_F_MAX] = g.thrust_min * max_specific, g.thrust_max * max_specific
    p[P_XY_INT_LIM], p[P_Z_INT_LIM] = g.xy_vel_int_lim, g.z_vel_int_lim
    p[P_RATE_INT_LIM:P_RATE_INT_LIM + 3] = g.rate_int_lim, g.rate_int_lim, g.yaw_rate_int_lim
    p[P_LAND_SPEED], p[P_LAND_CUT] = g.land_speed, g.land_cut_height
    p[P_MASS] = vehicle.mass
    p[P_J:P_J + 3] = vehicle.inertia
    p[P_G] = GRAVITY
    p[P_ROTOR_MAX] = vehicle.max_rotor_thrust
    p[P_DT_OUT], p[P_DT_IN] = div_out * timestep, div_in * timestep
    p[P_DIV_OUT], p[P_DIV_IN] = div_out, div_in
    p[P_AINV:P_AINV + 16] = np.linalg.inv(vehicle.allocation_matrix()).ravel()
    return p


def yaw_of(quaternions: np.ndarray) -> np.ndarray:
    """Heading (rad) of (..., 4) quaternions (w, x, y, z)."""
    w, x, y, z = np.moveaxis(np.asarray(quaternions, dtype=float), -1, 0)
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


# -- the kernel ------------------------------------------------------------------------------

@numba.njit(cache=True, inline="always")
def _clip(x, lo, hi):  # pragma: no cover - jitted
    return lo if x < lo else (hi if x > hi else x)


@numba.njit(cache=True, inline="always")
def _sign(x):  # pragma: no cover - jitted
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


@numba.njit(cache=True, inline="always")
def _braking_speed(d, acc, jerk):  # pragma: no cover - jitted
    """Highest speed from which braking at `acc`, reached at `jerk`, stops within `d`."""
    b = acc * acc / jerk
    return 0.5 * (math.sqrt(b * b + 8.0 * acc * d) - b)


@numba.njit(cache=True)
def _outer(i, qpos, qvel, P, S):  # pragma: no cover - jitted
    """Position, velocity and attitude-setpoint loops for drone i."""
    mode = S[i, MODE]
    age = S[i, T_AGE]
    S[i, T_AGE] = age + P[P_DT_OUT]
    if mode == MODE_OFF:
        return
    px, py, pz = qpos[i, 0], qpos[i, 1], qpos[i, 2]
    vx, vy, vz = qvel[i, 0], qvel[i, 1], qvel[i, 2]
    fvx = fvy = fvz = 0.0
    fax = fay = faz = 0.0
    descent = P[P_DESCENT]
    if mode == MODE_TRACK:
        # the target is a sample of a trajectory: follow it on, p + v t + a t^2 / 2, for
        # up to target_horizon s, then hold where that leads
        tau = min(age, P[P_HORIZON])
        h2 = 0.5 * tau * tau
        rx = S[i, T_POS] + S[i, T_VEL] * tau + S[i, T_ACC] * h2
        ry = S[i, T_POS + 1] + S[i, T_VEL + 1] * tau + S[i, T_ACC + 1] * h2
        rz = S[i, T_POS + 2] + S[i, T_VEL + 2] * tau + S[i, T_ACC + 2] * h2
        if age <= P[P_HORIZON]:
            fvx = S[i, T_VEL] + S[i, T_ACC] * tau
            fvy = S[i, T_VEL + 1] + S[i, T_ACC + 1] * tau
            fvz = S[i, T_VEL + 2] + S[i, T_ACC + 2] * tau
            fax, fay, faz = S[i, T_ACC], S[i, T_ACC + 1], S[i, T_ACC + 2]
        yaw_sp = S[i, T_YAW]
    elif mode == MODE_HOVER:
        rx, ry, rz = S[i, H_POS], S[i, H_POS + 1], S[i, H_POS + 2]
        yaw_sp = S[i, H_YAW]
    else:  # land: hold x, y; aim at the ground, descending at most at land_speed
        if pz < P[P_LAND_CUT]:
            S[i, MODE] = MODE_OFF
            for j in range(3):
                S[i, VEL_INT + j] = 0.0
                S[i, RATE_INT + j] = 0.0
            return
        rx, ry, rz = S[i, H_POS], S[i, H_POS + 1], 0.0
        descent = P[P_LAND_SPEED]
        yaw_sp = S[i, H_YAW]

    # position P, shaped: never faster than braking at *_acc, reached at *_jerk, allows
    # to stop on the target (v^2 / 2a + v a / 2j <= |e|)
    ex, ey, ez = rx - px, ry - py, rz - pz
    d = math.sqrt(ex * ex + ey * ey)
    cx = cy = 0.0
    if d > 0.0:
        s = min(P[P_XY_P] * d, _braking_speed(d, P[P_XY_ACC], P[P_XY_JERK]), P[P_U_MAX])
        cx, cy = s * ex / d, s * ey / d
    az_ = abs(ez)
    cz = min(P[P_Z_P] * az_, _braking_speed(az_, P[P_Z_ACC], P[P_Z_JERK]))
    if ez < 0.0:
        cz = -cz
    cz = _clip(cz, -descent, P[P_CLIMB])
    # the correction velocity follows that at most at *_acc, with its jerk limited to
    # *_jerk; its acceleration is fed forward (a jerk-limited profile, as PX4's)
    dt = P[P_DT_OUT]
    ecx, ecy = cx - S[i, CORR], cy - S[i, CORR + 1]
    en = math.sqrt(ecx * ecx + ecy * ecy)
    adx = ady = 0.0
    if en > 0.0:
        mag = min(P[P_XY_ACC], math.sqrt(2.0 * P[P_XY_JERK] * en))
        adx, ady = mag * ecx / en, mag * ecy / en
    dax, day = adx - S[i, CORR_ACC], ady - S[i, CORR_ACC + 1]
    dn = math.sqrt(dax * dax + day * day)
    lim = P[P_XY_JERK] * dt
    if dn > lim:
        dax, day = dax * lim / dn, day * lim / dn
    sax, say = S[i, CORR_ACC] + dax, S[i, CORR_ACC + 1] + day
    if sax * ecx + say * ecy > 0.0 and math.sqrt(sax * sax + say * say) * dt >= en:
        sax, say = ecx / dt, ecy / dt  # would pass the target velocity: land on it
    ez_ = cz - S[i, CORR + 2]
    adz = min(P[P_Z_ACC], math.sqrt(2.0 * P[P_Z_JERK] * abs(ez_)))
    if ez_ < 0.0:
        adz = -adz
    limz = P[P_Z_JERK] * dt
    saz = S[i, CORR_ACC + 2] + _clip(adz - S[i, CORR_ACC + 2], -limz, limz)
    if saz * ez_ > 0.0 and abs(saz) * dt >= abs(ez_):
        saz = ez_ / dt
    cx = S[i, CORR] + sax * dt
    cy = S[i, CORR + 1] + say * dt
    cz = S[i, CORR + 2] + saz * dt
    S[i, CORR], S[i, CORR + 1], S[i, CORR + 2] = cx, cy, cz
    S[i, CORR_ACC], S[i, CORR_ACC + 1], S[i, CORR_ACC + 2] = sax, say, saz
    fax, fay, faz = fax + sax, fay + say, faz + saz
    vsx, vsy = fvx + cx, fvy + cy
    h = math.sqrt(vsx * vsx + vsy * vsy)
    if h > P[P_XY_VEL_MAX]:
        k = P[P_XY_VEL_MAX] / h
        vsx, vsy = vsx * k, vsy * k
    vsz = _clip(fvz + cz, -P[P_DESCENT], P[P_CLIMB])

    # velocity PID (D on the measurement) plus acceleration feed-forward
    evx, evy, evz = vsx - vx, vsy - vy, vsz - vz
    dvx = (vx - S[i, VEL_PREV]) / dt
    dvy = (vy - S[i, VEL_PREV + 1]) / dt
    dvz = (vz - S[i, VEL_PREV + 2]) / dt
    S[i, VEL_PREV], S[i, VEL_PREV + 1], S[i, VEL_PREV + 2] = vx, vy, vz
    ax = fax + P[P_XY_VEL_P] * evx + S[i, VEL_INT] - P[P_XY_VEL_D] * dvx
    ay = fay + P[P_XY_VEL_P] * evy + S[i, VEL_INT + 1] - P[P_XY_VEL_D] * dvy
    az = faz + P[P_Z_VEL_P] * evz + S[i, VEL_INT + 2] - P[P_Z_VEL_D] * dvz

    # thrust vector: vertical first, then what tilt and total thrust leave for horizontal
    fz = az + P[P_G]
    sat_z = 0.0
    if fz > P[P_F_MAX]:
        fz = P[P_F_MAX]
        sat_z = 1.0
    elif fz < P[P_F_MIN]:
        fz = P[P_F_MIN]
        sat_z = -1.0
    h_lim = min(fz * P[P_TAN_TILT], math.sqrt(max(P[P_F_MAX] * P[P_F_MAX] - fz * fz, 0.0)))
    h = math.sqrt(ax * ax + ay * ay)
    sat_xy = False
    if h > h_lim:
        k = h_lim / h
        ax, ay = ax * k, ay * k
        sat_xy = True

    # integrators: conditional integration, then clamp
    lim = P[P_Z_INT_LIM]
    if not ((sat_z > 0.0 and evz > 0.0) or (sat_z < 0.0 and evz < 0.0)):
        S[i, VEL_INT + 2] = _clip(S[i, VEL_INT + 2] + P[P_Z_VEL_I] * evz * dt, -lim, lim)
    lim = P[P_XY_INT_LIM]
    if (not sat_xy) or evx * S[i, VEL_INT] < 0.0:
        S[i, VEL_INT] = _clip(S[i, VEL_INT] + P[P_XY_VEL_I] * evx * dt, -lim, lim)
    if (not sat_xy) or evy * S[i, VEL_INT + 1] < 0.0:
        S[i, VEL_INT + 1] = _clip(S[i, VEL_INT + 1] + P[P_XY_VEL_I] * evy * dt, -lim, lim)

    # attitude setpoint: body z along the thrust, body x toward the yaw setpoint
    norm = math.sqrt(ax * ax + ay * ay + fz * fz)
    if norm < 1e-9:
        bzx, bzy, bzz = 0.0, 0.0, 1.0
    else:
        bzx, bzy, bzz = ax / norm, ay / norm, fz / norm
    ycx, ycy = -math.sin(yaw_sp), math.cos(yaw_sp)
    bxx, bxy, bxz = ycy * bzz, -ycx * bzz, ycx * bzy - ycy * bzx
    n_bx = math.sqrt(bxx * bxx + bxy * bxy + bxz * bxz)
    bxx, bxy, bxz = bxx / n_bx, bxy / n_bx, bxz / n_bx
    byx = bzy * bxz - bzz * bxy
    byy = bzz * bxx - bzx * bxz
    byz = bzx * bxy - bzy * bxx
    # rotation matrix [bx by bz] (columns) to quaternion
    r00, r01, r02 = bxx, byx, bzx
    r10, r11, r12 = bxy, byy, bzy
    r20, r21, r22 = bxz, byz, bzz
    tr = r00 + r11 + r22
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        qw, qx, qy, qz = 0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s
    elif r00 > r11 and r00 > r22:
        s = math.sqrt(1.0 + r00 - r11 - r22) * 2.0
        qw, qx, qy, qz = (r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s
    elif r11 > r22:
        s = math.sqrt(1.0 + r11 - r00 - r22) * 2.0
        qw, qx, qy, qz = (r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s
    else:
        s = math.sqrt(1.0 + r22 - r00 - r11) * 2.0
        qw, qx, qy, qz = (r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s
    if qw < 0.0:
        qw, qx, qy, qz = -qw, -qx, -qy, -qz
    S[i, Q_SP], S[i, Q_SP + 1], S[i, Q_SP + 2], S[i, Q_SP + 3] = qw, qx, qy, qz
    S[i, THRUST_SP] = P[P_MASS] * norm


@numba.njit(cache=True)
def _inner(i, qpos, qvel, P, S, out):  # pragma: no cover - jitted
    """Attitude, body-rate loops and mixer for drone i; writes out[i]."""
    if S[i, MODE] == MODE_OFF:
        for r in range(4):
            out[i, r] = 0.0
        return
    w, x, y, z = qpos[i, 3], qpos[i, 4], qpos[i, 5], qpos[i, 6]
    nq = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / nq, x / nq, y / nq, z / nq
    dw, dx, dy, dz = S[i, Q_SP], S[i, Q_SP + 1], S[i, Q_SP + 2], S[i, Q_SP + 3]

    # attitude error, PX4 style: reduced attitude (thrust axis) first, yaw weighted
    ezx, ezy, ezz = 2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)
    edx, edy, edz = 2.0 * (dx * dz + dw * dy), 2.0 * (dy * dz - dw * dx), 1.0 - 2.0 * (dx * dx + dy * dy)
    crx = ezy * edz - ezz * edy
    cry = ezz * edx - ezx * edz
    crz = ezx * edy - ezy * edx
    dot = ezx * edx + ezy * edy + ezz * edz
    use_full = False
    if math.sqrt(crx * crx + cry * cry + crz * crz) < 1e-5 and dot < 0.0:
        use_full = True
    else:
        a0 = dot + math.sqrt((ezx * ezx + ezy * ezy + ezz * ezz) * (edx * edx + edy * edy + edz * edz))
        na = math.sqrt(a0 * a0 + crx * crx + cry * cry + crz * crz)
        a0, a1, a2, a3 = a0 / na, crx / na, cry / na, crz / na
        if abs(a1) > 1.0 - 1e-5 or abs(a2) > 1.0 - 1e-5:
            use_full = True
    if use_full:
        rw, rx, ry, rz = dw, dx, dy, dz
    else:  # red = a * q
        rw = a0 * w - a1 * x - a2 * y - a3 * z
        rx = a0 * x + a1 * w + a2 * z - a3 * y
        ry = a0 * y + a2 * w + a3 * x - a1 * z
        rz = a0 * z + a3 * w + a1 * y - a2 * x
    # mix = conj(red) * qd
    mw = rw * dw + rx * dx + ry * dy + rz * dz
    mz = rw * dz - rz * dw - rx * dy + ry * dx
    if mw < 0.0:
        mw, mz = -mw, -mz
    mw = _clip(mw, -1.0, 1.0)
    mz = _clip(mz, -1.0, 1.0)
    yw_ = P[P_YAW_W]
    cw, cz = math.cos(yw_ * math.acos(mw)), math.sin(yw_ * math.asin(mz))
    # qd2 = red * (cw, 0, 0, cz)
    tw = rw * cw - rz * cz
    tx = rx * cw + ry * cz
    ty = ry * cw - rx * cz
    tz = rz * cw + rw * cz
    # qe = conj(q) * qd2
    ew = w * tw + x * tx + y * ty + z * tz
    ex = w * tx - x * tw - y * tz + z * ty
    ey = w * ty - y * tw - z * tx + x * tz
    ez = w * tz - z * tw - x * ty + y * tx
    if ew < 0.0:
        ex, ey, ez = -ex, -ey, -ez
    spx = _clip(P[P_ATT_P] * 2.0 * ex, -P[P_RATE_MAX], P[P_RATE_MAX])
    spy = _clip(P[P_ATT_P + 1] * 2.0 * ey, -P[P_RATE_MAX + 1], P[P_RATE_MAX + 1])
    spz = _clip(P[P_ATT_P + 2] * 2.0 * ez, -P[P_RATE_MAX + 2], P[P_RATE_MAX + 2])

    # body-rate PID (D on the measurement), times inertia, plus gyroscopic term
    dt = P[P_DT_IN]
    ox, oy, oz = qvel[i, 3], qvel[i, 4], qvel[i, 5]
    erx, ery, erz = spx - ox, spy - oy, spz - oz
    dox = (ox - S[i, RATE_PREV]) / dt
    doy = (oy - S[i, RATE_PREV + 1]) / dt
    doz = (oz - S[i, RATE_PREV + 2]) / dt
    S[i, RATE_PREV], S[i, RATE_PREV + 1], S[i, RATE_PREV + 2] = ox, oy, oz
    alx = P[P_RATE_P] * erx + S[i, RATE_INT] - P[P_RATE_D] * dox
    aly = P[P_RATE_P + 1] * ery + S[i, RATE_INT + 1] - P[P_RATE_D + 1] * doy
    alz = P[P_RATE_P + 2] * erz + S[i, RATE_INT + 2] - P[P_RATE_D + 2] * doz
    jx, jy, jz = P[P_J], P[P_J + 1], P[P_J + 2]
    tqx = jx * alx + (oy * jz * oz - oz * jy * oy)
    tqy = jy * aly + (oz * jx * ox - ox * jz * oz)
    tqz = jz * alz + (ox * jy * oy - oy * jx * ox)
    # integrators, stopped in the direction the last mixer run could not deliver
    for j in range(3):
        e = erx if j == 0 else (ery if j == 1 else erz)
        sat = S[i, SAT + j]
        if not ((sat > 0.0 and e > 0.0) or (sat < 0.0 and e < 0.0)):
            lim = P[P_RATE_INT_LIM + j]
            S[i, RATE_INT + j] = _clip(S[i, RATE_INT + j] + P[P_RATE_I + j] * e * dt, -lim, lim)

    # mixer: collective and roll/pitch first, yaw last
    fmax = P[P_ROTOR_MAX]
    thrust = S[i, THRUST_SP]
    dmax = -1e300
    dmin = 1e300
    for r in range(4):
        dr = P[P_AINV + 4 * r + 1] * tqx + P[P_AINV + 4 * r + 2] * tqy
        dmax = max(dmax, dr)
        dmin = min(dmin, dr)
    span = dmax - dmin
    sat_x = sat_y = sat_yaw = 0.0
    if span > fmax:
        k = fmax / span
        sat_x, sat_y = _sign(tqx), _sign(tqy)
        tqx, tqy = tqx * k, tqy * k
    lower = -1e300
    upper = 1e300
    for r in range(4):
        a = P[P_AINV + 4 * r]
        c = a * thrust + P[P_AINV + 4 * r + 1] * tqx + P[P_AINV + 4 * r + 2] * tqy
        lower = max(lower, (0.0 - c) / a)
        upper = min(upper, (fmax - c) / a)
    if lower <= upper:
        shift = min(max(0.0, lower), upper)
    else:
        shift = 0.5 * (lower + upper)
    thrust += shift
    scale = 1.0
    for r in range(4):
        b = P[P_AINV + 4 * r] * thrust + P[P_AINV + 4 * r + 1] * tqx + P[P_AINV + 4 * r + 2] * tqy
        yr = P[P_AINV + 4 * r + 3] * tqz
        if yr > 0.0:
            scale = min(scale, (fmax - b) / yr)
        elif yr < 0.0:
            scale = min(scale, (0.0 - b) / yr)
    scale = max(scale, 0.0)
    if scale < 1.0:
        sat_yaw = _sign(tqz)
    for r in range(4):
        b = P[P_AINV + 4 * r] * thrust + P[P_AINV + 4 * r + 1] * tqx + P[P_AINV + 4 * r + 2] * tqy
        out[i, r] = _clip(b + scale * P[P_AINV + 4 * r + 3] * tqz, 0.0, fmax)
    S[i, SAT], S[i, SAT + 1], S[i, SAT + 2] = sat_x, sat_y, sat_yaw


@numba.njit(cache=True)
def _row_finite(qpos, qvel, i):  # pragma: no cover - jitted
    for k in range(7):
        if not math.isfinite(qpos[i, k]):
            return False
    for k in range(6):
        if not math.isfinite(qvel[i, k]):
            return False
    return True


@numba.njit(cache=True)
def cascade_step(step_index, qpos, qvel, P, S, out):  # pragma: no cover - jitted
    """One physics step of the whole swarm: outer loops if due, inner loops if due."""
    div_in = int(P[P_DIV_IN])
    if step_index % div_in != 0:
        return
    do_outer = step_index % int(P[P_DIV_OUT]) == 0
    for i in range(qpos.shape[0]):
        if not _row_finite(qpos, qvel, i):
            for r in range(4):
                out[i, r] = np.nan
            continue
        if do_outer:
            _outer(i, qpos, qvel, P, S)
        _inner(i, qpos, qvel, P, S, out)


# -- the controller --------------------------------------------------------------------------

@dataclass(frozen=True)
class LoopRate:
    """When one loop of the cascade runs."""

    loop: str
    hz: float            # updates per second
    every_steps: int     # physics steps between updates
    stage: str           # "outer" or "inner"


class CascadeController:
    """PX4-style cascade for n drones at once; implements `urbansim.protocols.FlightController`.

    `gains` default to `assets/gains.toml`; `guard` (a `TargetGuard`) if given cleans every
    target set in `set_targets`. Besides tracking targets, `hover(mask)` holds drones where
    they are and `land(mask)` brings them down and cuts their rotors; `track(mask)` hands
    them back to the targets.
    """

    def __init__(self, gains: ControllerGains | None = None, guard=None) -> None:
        self.gains = (gains if gains is not None else load_gains()).validate()
        self.guard = guard
        self._qpos: np.ndarray | None = None
        self._n = 0
        self._timestep: float | None = None
        self.params = np.zeros(P_SIZE)
        self.state = np.zeros((0, S_SIZE))
        self._out = np.zeros((0, 4))
        self.nonfinite_targets = np.zeros(0, dtype=np.int64)  # per drone: target rows replaced by a hold
        self._warned_nonfinite = np.zeros(0, dtype=bool)

    # -- protocol ---------------------------------------------------------------------------
    def reset(self, vehicle: VehicleParams, timestep: float, qpos: np.ndarray, qvel: np.ndarray) -> None:
        """Bind to n = len(qpos) drones of `vehicle` stepped every `timestep` s; `qpos` (n, 7)
        and `qvel` (n, 6) are the live state views. Targets = where each drone is now."""
        n = qpos.shape[0]
        self._n = n
        self._timestep = timestep
        self._qpos = qpos
        self.params = pack_params(self.gains, vehicle, timestep)
        s = np.zeros((n, S_SIZE))
        pos = np.asarray(qpos[:, :3], dtype=float)
        yaw = yaw_of(qpos[:, 3:7])
        s[:, T_POS:T_POS + 3] = pos
        s[:, T_YAW] = yaw
        s[:, H_POS:H_POS + 3] = pos
        s[:, H_YAW] = yaw
        s[:, MODE] = MODE_TRACK
        s[:, VEL_PREV:VEL_PREV + 3] = qvel[:, :3]
        s[:, RATE_PREV:RATE_PREV + 3] = qvel[:, 3:6]
        s[:, Q_SP] = np.cos(yaw / 2)
        s[:, Q_SP + 3] = np.sin(yaw / 2)
        s[:, THRUST_SP] = vehicle.weight
        self.state = s
        self._out = np.full((n, 4), vehicle.hover_rotor_thrust)
        self.nonfinite_targets = np.zeros(n, dtype=np.int64)
        self._warned_nonfinite = np.zeros(n, dtype=bool)
        if self.guard is not None:
            self.guard.reset(n)

    def set_targets(self, targets: Targets) -> None:
        """Take the planner's targets (held until the next call) for the drones in track mode."""
        n = self._require_bound()
        pos = np.array(targets.position, dtype=float)
        if pos.shape != (n, 3):
            raise ValueError(f"targets.position must be ({n}, 3) for this world, got {pos.shape}")
        vel = self._optional(targets.velocity, (n, 3), "velocity")
        acc = self._optional(targets.acceleration, (n, 3), "acceleration")
        yaw = None if targets.yaw is None else self._optional(targets.yaw, (n,), "yaw")
        bad = ~(np.isfinite(pos).all(axis=1) & np.isfinite(vel).all(axis=1) & np.isfinite(acc).all(axis=1))
        if yaw is not None:
            bad |= ~np.isfinite(yaw)
        if bad.any():
            self._hold_bad(bad, pos, vel, acc)
        if self.guard is not None:
            pos, clipped = self.guard.apply(pos)
            if clipped.any():  # a moved target is a hold point: drop the feed-forward there
                vel[clipped] = 0.0
                acc[clipped] = 0.0
        s = self.state
        s[:, T_POS:T_POS + 3] = pos
        s[:, T_VEL:T_VEL + 3] = vel
        s[:, T_ACC:T_ACC + 3] = acc
        s[:, T_AGE] = 0.0
        if yaw is not None:
            good = ~bad
            s[good, T_YAW] = yaw[good]

    def step(self, step_index: int, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        """(n, 4) rotor thrust commands, N; the returned array is reused on every call."""
        cascade_step(step_index, qpos, qvel, self.params, self.state, self._out)
        return self._out

    # -- commands ---------------------------------------------------------------------------
    def hover(self, mask: np.ndarray | None = None) -> None:
        """Hold the drones in `mask` (all if None) at their current position and heading."""
        m = self._mask(mask)
        self._capture(m)
        self.state[m, MODE] = MODE_HOVER

    def land(self, mask: np.ndarray | None = None) -> None:
        """Descend at `land_speed` over the current x, y; cut the rotors below `land_cut_height`."""
        m = self._mask(mask)
        self._capture(m & (self.state[:, MODE] != MODE_LAND))
        self.state[m & (self.state[:, MODE] != MODE_OFF), MODE] = MODE_LAND

    def track(self, mask: np.ndarray | None = None) -> None:
        """Hand the drones in `mask` back to the planner's targets (also restarts landed ones)."""
        m = self._mask(mask)
        self.state[m, MODE] = MODE_TRACK

    @property
    def modes(self) -> list[str]:
        """Each drone's mode: 'track', 'hover', 'land' or 'off'."""
        return [MODE_NAMES[float(v)] for v in self.state[:, MODE]]

    def schedule(self, timestep: float | None = None) -> tuple[LoopRate, ...]:
        """Which loop runs at which rate, for the bound world (or `timestep`, s)."""
        if timestep is None:
            from urbansim import defaults
            timestep = self._timestep if self._timestep is not None else defaults.PHYSICS_TIMESTEP
        div_out, div_in = self.gains.divisors(timestep)
        outer = 1.0 / (div_out * timestep)
        inner = 1.0 / (div_in * timestep)
        return (LoopRate("position P (shaped)", outer, div_out, "outer"),
                LoopRate("velocity PID + feed-forward", outer, div_out, "outer"),
                LoopRate("thrust vector + attitude setpoint", outer, div_out, "outer"),
                LoopRate("attitude P (quaternion)", inner, div_in, "inner"),
                LoopRate("body-rate PID + gyroscopic", inner, div_in, "inner"),
                LoopRate("mixer", inner, div_in, "inner"))

    # -- helpers ----------------------------------------------------------------------------
    def _require_bound(self) -> int:
        if self._qpos is None:
            raise RuntimeError("CascadeController.reset(vehicle, timestep, qpos, qvel) must be called before use")
        return self._n

    def _mask(self, mask: np.ndarray | None) -> np.ndarray:
        n = self._require_bound()
        if mask is None:
            return np.ones(n, dtype=bool)
        m = np.asarray(mask)
        if m.dtype != np.bool_:
            idx = m.astype(np.int64).ravel()
            m = np.zeros(n, dtype=bool)
            m[idx] = True
        if m.shape != (n,):
            raise ValueError(f"mask must be ({n},) bool or drone indices, got shape {m.shape}")
        return m

    def _capture(self, m: np.ndarray) -> None:
        assert self._qpos is not None
        self.state[m, H_POS:H_POS + 3] = self._qpos[m, :3]
        self.state[m, H_YAW] = yaw_of(self._qpos[m, 3:7])

    @staticmethod
    def _optional(value, shape, name) -> np.ndarray:
        if value is None:
            return np.zeros(shape)
        a = np.array(value, dtype=float)
        if a.shape != shape:
            raise ValueError(f"targets.{name} must be {shape} for this world, got {a.shape}")
        return a

    def _hold_bad(self, bad: np.ndarray, pos: np.ndarray, vel: np.ndarray, acc: np.ndarray) -> None:
        assert self._qpos is not None
        pos[bad] = self._qpos[bad, :3]
        vel[bad] = 0.0
        acc[bad] = 0.0
        self.nonfinite_targets[bad] += 1
        for i in np.flatnonzero(bad & ~self._warned_nonfinite):
            warnings.warn(f"drone {i}: target is not finite; holding at {np.round(pos[i], 3).tolist()} m "
                          "instead (counted in CascadeController.nonfinite_targets)", RuntimeWarning,
                          stacklevel=3)
        self._warned_nonfinite |= bad
