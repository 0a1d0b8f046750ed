"""The batched cascade flight controller: position -> velocity -> attitude -> rate -> mixer.

One `CascadeController` flies the whole swarm. Its state is two preallocated numpy
structured arrays made in `reset`, which the loops read by field name:
- `params`, one record of dtype `PARAMS` (shape (1,)): the gains and vehicle constants the
  kernel needs, derived once per reset by `pack_params` (`xy_p`, `att_p` (3,), `inertia`
  (3,), the inverse allocation `ainv` (4, 4), the loop periods and divisors, ...);
- `state`, one record of dtype `STATE` per drone (shape (n,)): its targets (`target_pos`,
  `target_vel`, `target_acc`, `target_yaw`, `target_age`), hold point (`hold_pos`,
  `hold_yaw`), `mode` (one of MODE_*) and loop memory (`vel_int`, `vel_prev`, `rate_int`,
  `rate_prev`, `q_sp`, `thrust_sp`, `sat`, `corr`, `corr_acc`).
Outside the kernel a field is a view over all drones: `ctrl.state["hold_pos"]` is (n, 3).
The loops run in one numba kernel per physics step, over all drones, with no per-drone
Python; inside it `S[i]` is drone i's record and `S[i].vel_int[2]` compiles to a load at a
fixed offset, as a column of a flat (n, k) table would. Chosen by profiling: the compiled
loops run no slower on records than on a flat table, and a structref or a namedtuple of
named arrays would cost 0.3 to 0.7 us more per call to dispatch. The two record arrays
reach the kernel as float64 views of their bytes (`as_words`), which it views back as
records, because numba dispatches plain float arrays on its fast path and would spend
about 0.1 us more per call on each structured one. Each stage of the loops is
a jitted helper of its own (`_shaped_correction`, `_follow_xy`, `_velocity_pid`,
`_thrust_vector`, `_attitude_setpoint`, `_attitude_error`, `_rate_pid`, `_mix`, ...),
inlined into `_outer` and `_inner` (inline="always": left as separate calls, they made a
step about twice as slow for 25 drones, several times for one).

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
  trajectory shaping); plus the reference velocity and acceleration, the part of the
  acceleration that would push past a clipped climb, descent or speed limit dropped;
  velocity PID; then
  the thrust vector with vertical priority and the tilt limit, then the attitude setpoint
  (body z along the thrust, yaw from the target) and the collective thrust.
- inner, every `inner_hz` (default 250 Hz, every physics step): quaternion attitude error
  with reduced (roll/pitch first) attitude and yaw weight as in PX4, P to a rate setpoint;
  body-rate PID times the inertia plus the gyroscopic term omega x J omega; mixer.
Between inner updates the last command is held.

Saturation and anti-windup: speed, climb and descent rates, tilt, collective thrust and
body rates are clamped; the velocity integrators stop integrating in the direction of a
thrust or tilt saturation, the rate integrators in the direction of a mixer saturation
reported by the previous mixer run; all integrators are clamped. The horizontal velocity
integrator is scheduled: `xy_vel_i` near a held setpoint (small velocity setpoint and
error: `xy_vel_i_speed`, `xy_vel_i_error`), `xy_vel_i_track` elsewhere
(`_velocity_integrators` says why).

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
from urbansim.stepping import PhysicsStepper, physics_ready, physics_step
from urbansim.vehicle import GRAVITY, VehicleParams

# -- per-drone modes --------------------------------------------------------------------------
MODE_TRACK = 0   # follow the planner's targets
MODE_HOVER = 1   # hold the position and yaw captured by hover()
MODE_LAND = 2    # descend at land_speed over the captured x, y; rotors cut near the ground
MODE_OFF = 3     # rotors cut (landed)
MODE_NAMES = {MODE_TRACK: "track", MODE_HOVER: "hover", MODE_LAND: "land", MODE_OFF: "off"}

# -- the records the kernel reads ------------------------------------------------------------
# Every field is 8 bytes wide, so a record is a whole number of float64 words (`as_words`);
# align=True keeps that so should a narrower field ever be added.
PARAMS = np.dtype([
    # position loop
    ("xy_p", "f8"), ("z_p", "f8"),                 # 1/s
    ("xy_acc", "f8"), ("z_acc", "f8"),             # m/s^2, braking that shapes the approach
    ("xy_jerk", "f8"), ("z_jerk", "f8"),           # m/s^3
    ("horizon", "f8"),                             # s, longest a target is propagated along its velocity and acceleration
    ("u_max", "f8"), ("xy_vel_max", "f8"),         # m/s
    ("climb", "f8"), ("descent", "f8"),            # m/s
    ("land_speed", "f8"), ("land_cut", "f8"),      # m/s, m
    # velocity loop
    ("xy_vel_p", "f8"), ("xy_vel_i", "f8"), ("xy_vel_d", "f8"),
    ("z_vel_p", "f8"), ("z_vel_i", "f8"), ("z_vel_d", "f8"),
    ("xy_int_lim", "f8"), ("z_int_lim", "f8"),     # m/s^2
    ("xy_int_speed", "f8"), ("xy_int_err", "f8"),  # m/s, the horizontal integrator runs at xy_vel_i below both (setpoint, error)
    ("xy_vel_i_track", "f8"),                      # 1/s^2, its gain outside them (tracking)
    # thrust vector
    ("tan_tilt", "f8"),
    ("f_min", "f8"), ("f_max", "f8"),              # specific collective thrust floor and ceiling, m/s^2
    ("g", "f8"), ("mass", "f8"),                   # m/s^2, kg
    # attitude and body rates: roll, pitch, yaw
    ("att_p", "f8", (3,)), ("yaw_weight", "f8"),
    ("rate_max", "f8", (3,)),                      # rad/s
    ("rate_p", "f8", (3,)), ("rate_i", "f8", (3,)), ("rate_d", "f8", (3,)),
    ("rate_int_lim", "f8", (3,)),                  # rad/s^2
    ("inertia", "f8", (3,)),                       # principal, kg m^2
    # mixer
    ("rotor_max", "f8"),                           # per-rotor thrust limit, N
    ("ainv", "f8", (4, 4)),                        # inverse allocation: rotor thrusts from [T, tx, ty, tz]
    # schedule
    ("dt_out", "f8"), ("dt_in", "f8"),             # s between outer / inner updates
    ("div_out", "i8"), ("div_in", "i8"),           # physics steps between outer / inner updates
], align=True)

STATE = np.dtype([
    ("target_pos", "f8", (3,)),   # m
    ("target_vel", "f8", (3,)),   # m/s, feed-forward
    ("target_acc", "f8", (3,)),   # m/s^2, feed-forward
    ("target_yaw", "f8"),         # rad
    ("hold_pos", "f8", (3,)),     # m, hover / land
    ("hold_yaw", "f8"),           # rad
    ("mode", "i8"),               # one of MODE_*
    ("vel_int", "f8", (3,)),      # velocity integrators, m/s^2
    ("vel_prev", "f8", (3,)),     # velocity at the last outer update (for D), m/s
    ("rate_int", "f8", (3,)),     # body-rate integrators, rad/s^2
    ("rate_prev", "f8", (3,)),    # body rates at the last inner update (for D), rad/s
    ("q_sp", "f8", (4,)),         # attitude setpoint (w, x, y, z)
    ("thrust_sp", "f8"),          # collective thrust setpoint, N
    ("sat", "f8", (3,)),          # last mixer saturation per torque axis: +1 / -1 the sign cut, 0 none
    ("corr", "f8", (3,)),         # shaped correction velocity of the position loop, m/s
    ("corr_acc", "f8", (3,)),     # its acceleration (fed forward), m/s^2
    ("target_age", "f8"),         # time since set_targets at the coming outer update, s
], align=True)


def pack_params(gains: ControllerGains, vehicle: VehicleParams, timestep: float) -> np.ndarray:
    """The parameter record the kernel reads, derived once per reset: shape (1,), dtype `PARAMS`."""
    g = gains.validate()
    div_out, div_in = g.divisors(timestep)
    params = np.zeros(1, PARAMS)
    p = params[0]
    p["xy_p"], p["z_p"], p["xy_acc"], p["z_acc"] = g.xy_p, g.z_p, g.xy_acc, g.z_acc
    p["xy_jerk"], p["z_jerk"] = g.xy_jerk, g.z_jerk
    p["horizon"] = g.target_horizon
    p["xy_vel_p"], p["xy_vel_i"], p["xy_vel_d"] = g.xy_vel_p, g.xy_vel_i, g.xy_vel_d
    p["z_vel_p"], p["z_vel_i"], p["z_vel_d"] = g.z_vel_p, g.z_vel_i, g.z_vel_d
    p["att_p"] = g.roll_p, g.pitch_p, g.yaw_p
    p["yaw_weight"] = g.yaw_weight
    p["rate_p"] = g.rollrate_p, g.pitchrate_p, g.yawrate_p
    p["rate_i"] = g.rollrate_i, g.pitchrate_i, g.yawrate_i
    p["rate_d"] = g.rollrate_d, g.pitchrate_d, g.yawrate_d
    p["u_max"], p["xy_vel_max"] = g.u_max, g.xy_vel_max
    p["climb"], p["descent"] = g.climb_rate, g.descent_rate
    p["tan_tilt"] = math.tan(math.radians(g.max_tilt_deg))
    p["rate_max"] = np.radians([g.max_roll_rate_deg, g.max_pitch_rate_deg, g.max_yaw_rate_deg])
    max_specific = 4.0 * vehicle.max_rotor_thrust / vehicle.mass
    p["f_min"], p["f_max"] = g.thrust_min * max_specific, g.thrust_max * max_specific
    p["xy_int_lim"], p["z_int_lim"] = g.xy_vel_int_lim, g.z_vel_int_lim
    p["xy_int_speed"], p["xy_int_err"] = g.xy_vel_i_speed, g.xy_vel_i_error
    p["xy_vel_i_track"] = g.xy_vel_i_tracking
    p["rate_int_lim"] = g.rate_int_lim, g.rate_int_lim, g.yaw_rate_int_lim
    p["land_speed"], p["land_cut"] = g.land_speed, g.land_cut_height
    p["mass"] = vehicle.mass
    p["inertia"] = vehicle.inertia
    p["g"] = GRAVITY
    p["rotor_max"] = vehicle.max_rotor_thrust
    p["dt_out"], p["dt_in"] = div_out * timestep, div_in * timestep
    p["div_out"], p["div_in"] = div_out, div_in
    p["ainv"] = np.linalg.inv(vehicle.allocation_matrix())
    return params


def yaw_of(quaternions: np.ndarray) -> np.ndarray:
    """Heading (rad) of (..., 4) quaternions (w, x, y, z)."""
    w, x, y, z = np.moveaxis(np.asarray(quaternions, dtype=float), -1, 0)
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


# -- the kernel ------------------------------------------------------------------------------
# `p` is the parameter record, `s` one drone's state record; both are references into the
# arrays, so the helpers write the drone's loop memory in place.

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


@numba.njit(cache=True, inline="always")
def _track_reference(p, s, age):  # pragma: no cover - jitted
    """The target sampled `age` s ago, followed on: reference position, velocity and acceleration.

    p + v t + a t^2 / 2 for t up to `horizon`, then held where that leads (no feed-forward).
    """
    tau = min(age, p.horizon)
    h2 = 0.5 * tau * tau
    tp, tv, ta = s.target_pos, s.target_vel, s.target_acc
    rx = tp[0] + tv[0] * tau + ta[0] * h2
    ry = tp[1] + tv[1] * tau + ta[1] * h2
    rz = tp[2] + tv[2] * tau + ta[2] * h2
    fvx = fvy = fvz = 0.0
    fax = fay = faz = 0.0
    if age <= p.horizon:
        fvx = tv[0] + ta[0] * tau
        fvy = tv[1] + ta[1] * tau
        fvz = tv[2] + ta[2] * tau
        fax, fay, faz = ta[0], ta[1], ta[2]
    return rx, ry, rz, fvx, fvy, fvz, fax, fay, faz


@numba.njit(cache=True, inline="always")
def _shaped_correction(p, ex, ey, ez, descent):  # pragma: no cover - jitted
    """Position P, shaped: the correction velocity toward a position error (ex, ey, ez).

    Never faster than braking at *_acc, reached at *_jerk, allows to stop on the target
    (v^2 / 2a + v a / 2j <= |e|); horizontal speed at most u_max, vertical within
    [-descent, climb].
    """
    d = math.sqrt(ex * ex + ey * ey)
    cx = cy = 0.0
    if d > 0.0:
        v = min(p.xy_p * d, _braking_speed(d, p.xy_acc, p.xy_jerk), p.u_max)
        cx, cy = v * ex / d, v * ey / d
    az_ = abs(ez)
    cz = min(p.z_p * az_, _braking_speed(az_, p.z_acc, p.z_jerk))
    if ez < 0.0:
        cz = -cz
    cz = _clip(cz, -descent, p.climb)
    return cx, cy, cz


@numba.njit(cache=True, inline="always")
def _follow_xy(p, s, cx, cy, dt):  # pragma: no cover - jitted
    """Horizontal acceleration that follows the correction velocity (cx, cy), jerk-limited.

    Heads for it at most at xy_acc (less when close, as a jerk-limited stop would), its
    change limited to xy_jerk dt, and lands exactly on it rather than pass it.
    """
    ecx, ecy = cx - s.corr[0], cy - s.corr[1]
    en = math.sqrt(ecx * ecx + ecy * ecy)
    adx = ady = 0.0
    if en > 0.0:
        mag = min(p.xy_acc, math.sqrt(2.0 * p.xy_jerk * en))
        adx, ady = mag * ecx / en, mag * ecy / en
    dax, day = adx - s.corr_acc[0], ady - s.corr_acc[1]
    dn = math.sqrt(dax * dax + day * day)
    lim = p.xy_jerk * dt
    if dn > lim:
        dax, day = dax * lim / dn, day * lim / dn
    sax, say = s.corr_acc[0] + dax, s.corr_acc[1] + day
    if sax * ecx + say * ecy > 0.0 and math.sqrt(sax * sax + say * say) * dt >= en:
        sax, say = ecx / dt, ecy / dt  # would pass the target velocity: land on it
    return sax, say


@numba.njit(cache=True, inline="always")
def _follow_z(p, s, cz, dt):  # pragma: no cover - jitted
    """Vertical counterpart of `_follow_xy`, at z_acc and z_jerk."""
    ez_ = cz - s.corr[2]
    adz = min(p.z_acc, math.sqrt(2.0 * p.z_jerk * abs(ez_)))
    if ez_ < 0.0:
        adz = -adz
    limz = p.z_jerk * dt
    saz = s.corr_acc[2] + _clip(adz - s.corr_acc[2], -limz, limz)
    if saz * ez_ > 0.0 and abs(saz) * dt >= abs(ez_):
        saz = ez_ / dt
    return saz


@numba.njit(cache=True, inline="always")
def _velocity_setpoint(p, vx, vy, vz):  # pragma: no cover - jitted
    """(vx, vy, vz) within the horizontal speed limit and the climb / descent rates."""
    h = math.sqrt(vx * vx + vy * vy)
    if h > p.xy_vel_max:
        k = p.xy_vel_max / h
        vx, vy = vx * k, vy * k
    return vx, vy, _clip(vz, -p.descent, p.climb)


@numba.njit(cache=True, inline="always")
def _limit_feed_forward(p, wx, wy, wz, vsx, vsy, fax, fay, faz):  # pragma: no cover - jitted
    """The feed-forward acceleration, less what pushes past a velocity limit the setpoint
    (wanted: (wx, wy, wz)) was clipped at: a climb, descent or speed already at its limit
    must not be accelerated further, or the flown speed overshoots the limit."""
    if (wz > p.climb and faz > 0.0) or (wz < -p.descent and faz < 0.0):
        faz = 0.0
    if wx * wx + wy * wy > p.xy_vel_max * p.xy_vel_max:
        h = math.sqrt(vsx * vsx + vsy * vsy)
        if h > 0.0:
            ux, uy = vsx / h, vsy / h
            along = fax * ux + fay * uy
            if along > 0.0:
                fax, fay = fax - along * ux, fay - along * uy
    return fax, fay, faz


@numba.njit(cache=True, inline="always")
def _velocity_pid(p, s, vsx, vsy, vsz, vx, vy, vz, fax, fay, faz, dt):  # pragma: no cover - jitted
    """Velocity PID (D on the measurement) plus the feed-forward (fax, fay, faz).

    Returns the acceleration command and the velocity error; updates `vel_prev`. The
    integrators are advanced later, once the saturations are known.
    """
    evx, evy, evz = vsx - vx, vsy - vy, vsz - vz
    prev = s.vel_prev
    dvx = (vx - prev[0]) / dt
    dvy = (vy - prev[1]) / dt
    dvz = (vz - prev[2]) / dt
    prev[0], prev[1], prev[2] = vx, vy, vz
    vi = s.vel_int
    ax = fax + p.xy_vel_p * evx + vi[0] - p.xy_vel_d * dvx
    ay = fay + p.xy_vel_p * evy + vi[1] - p.xy_vel_d * dvy
    az = faz + p.z_vel_p * evz + vi[2] - p.z_vel_d * dvz
    return ax, ay, az, evx, evy, evz


@numba.njit(cache=True, inline="always")
def _thrust_vector(p, ax, ay, az):  # pragma: no cover - jitted
    """Specific thrust (ax, ay, fz) for an acceleration command, with the tilt limit.

    Vertical first: fz within [f_min, f_max]; then the horizontal part scaled to what the
    tilt limit and the total thrust leave. Also returns the saturations (sat_z: +1 / -1
    the side cut, 0 none; sat_xy: horizontal cut).
    """
    fz = az + p.g
    sat_z = 0.0
    if fz > p.f_max:
        fz = p.f_max
        sat_z = 1.0
    elif fz < p.f_min:
        fz = p.f_min
        sat_z = -1.0
    h_lim = min(fz * p.tan_tilt, math.sqrt(max(p.f_max * p.f_max - fz * fz, 0.0)))
    h = math.sqrt(ax * ax + ay * ay)
    sat_xy = False
    if h > h_lim:
        k = h_lim / h
        ax, ay = ax * k, ay * k
        sat_xy = True
    return ax, ay, fz, sat_z, sat_xy


@numba.njit(cache=True, inline="always")
def _velocity_integrators(p, s, vsx, vsy, vsz, evx, evy, evz, sat_z, sat_xy, dt):  # pragma: no cover - jitted
    """Conditional integration (not into a saturation), then clamp.

    The horizontal integrators run at `xy_vel_i` only near a held setpoint: while the
    velocity setpoint (vsx, vsy, vsz), vertical part included, and the horizontal velocity
    error are both small (`xy_int_speed`, `xy_int_err`). There a steady push, a wind or a
    gust is what the error is made of. While tracking, climbing or descending it is mostly
    the loops' lag, the hull's drag along the path and the coupling of a changing thrust
    into the horizontal, which a strong integrator would store and spend as overshoot,
    lateral drift and extra tilt when the drone turns, stops or levels off; there they run
    at `xy_vel_i_track`, enough to take up the drag of a long leg.
    """
    vi = s.vel_int
    lim = p.z_int_lim
    if not ((sat_z > 0.0 and evz > 0.0) or (sat_z < 0.0 and evz < 0.0)):
        vi[2] = _clip(vi[2] + p.z_vel_i * evz * dt, -lim, lim)
    lim = p.xy_int_lim
    ki = p.xy_vel_i_track
    if (vsx * vsx + vsy * vsy + vsz * vsz <= p.xy_int_speed * p.xy_int_speed
            and evx * evx + evy * evy <= p.xy_int_err * p.xy_int_err):
        ki = p.xy_vel_i
    if (not sat_xy) or evx * vi[0] < 0.0:
        vi[0] = _clip(vi[0] + ki * evx * dt, -lim, lim)
    if (not sat_xy) or evy * vi[1] < 0.0:
        vi[1] = _clip(vi[1] + ki * evy * dt, -lim, lim)


@numba.njit(cache=True, inline="always")
def _matrix_to_quat(r00, r01, r02, r10, r11, r12, r20, r21, r22):  # pragma: no cover - jitted
    """Rotation matrix to quaternion (w, x, y, z), Shepperd's method, canonical (w >= 0)."""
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
    return qw, qx, qy, qz


@numba.njit(cache=True, inline="always")
def _attitude_setpoint(fx, fy, fz, yaw_sp):  # pragma: no cover - jitted
    """Attitude with body z along the thrust (fx, fy, fz) and body x toward `yaw_sp`.

    Returns the quaternion and |f|.
    """
    norm = math.sqrt(fx * fx + fy * fy + fz * fz)
    if norm < 1e-9:
        bzx, bzy, bzz = 0.0, 0.0, 1.0
    else:
        bzx, bzy, bzz = fx / norm, fy / norm, fz / norm
    ycx, ycy = -math.sin(yaw_sp), math.cos(yaw_sp)
    bxx, bxy, bxz = ycy * bzz, -ycx * bzz, ycx * bzy - ycy * bzx
    n_bx = math.sqrt(bxx * bxx + bxy * bxy + bxz * bxz)
    bxx, bxy, bxz = bxx / n_bx, bxy / n_bx, bxz / n_bx
    byx = bzy * bxz - bzz * bxy
    byy = bzz * bxx - bzx * bxz
    byz = bzx * bxy - bzy * bxx
    qw, qx, qy, qz = _matrix_to_quat(bxx, byx, bzx, bxy, byy, bzy, bxz, byz, bzz)  # columns bx, by, bz
    return qw, qx, qy, qz, norm


@numba.njit(cache=True)
def _outer(p, s, qpos, qvel, i):  # pragma: no cover - jitted
    """Position, velocity and attitude-setpoint loops for drone i (state record `s`)."""
    mode = s.mode
    age = s.target_age
    s.target_age = age + p.dt_out
    if mode == MODE_OFF:
        return
    px, py, pz = qpos[i, 0], qpos[i, 1], qpos[i, 2]
    vx, vy, vz = qvel[i, 0], qvel[i, 1], qvel[i, 2]
    fvx = fvy = fvz = 0.0
    fax = fay = faz = 0.0
    descent = p.descent
    if mode == MODE_TRACK:
        rx, ry, rz, fvx, fvy, fvz, fax, fay, faz = _track_reference(p, s, age)
        yaw_sp = s.target_yaw
    elif mode == MODE_HOVER:
        rx, ry, rz = s.hold_pos[0], s.hold_pos[1], s.hold_pos[2]
        yaw_sp = s.hold_yaw
    else:  # land: hold x, y; aim at the ground, descending at most at land_speed
        if pz < p.land_cut:
            s.mode = MODE_OFF
            for j in range(3):
                s.vel_int[j] = 0.0
                s.rate_int[j] = 0.0
            return
        rx, ry, rz = s.hold_pos[0], s.hold_pos[1], 0.0
        descent = p.land_speed
        yaw_sp = s.hold_yaw

    cx, cy, cz = _shaped_correction(p, rx - px, ry - py, rz - pz, descent)
    # the correction velocity follows that at most at *_acc, with its jerk limited to
    # *_jerk; its acceleration is fed forward (a jerk-limited profile, as PX4's)
    dt = p.dt_out
    sax, say = _follow_xy(p, s, cx, cy, dt)
    saz = _follow_z(p, s, cz, dt)
    corr, corr_acc = s.corr, s.corr_acc
    cx = corr[0] + sax * dt
    cy = corr[1] + say * dt
    cz = corr[2] + saz * dt
    corr[0], corr[1], corr[2] = cx, cy, cz
    corr_acc[0], corr_acc[1], corr_acc[2] = sax, say, saz
    fax, fay, faz = fax + sax, fay + say, faz + saz
    wx, wy, wz = fvx + cx, fvy + cy, fvz + cz
    vsx, vsy, vsz = _velocity_setpoint(p, wx, wy, wz)
    fax, fay, faz = _limit_feed_forward(p, wx, wy, wz, vsx, vsy, fax, fay, faz)

    # velocity PID plus acceleration feed-forward, then the thrust vector
    ax, ay, az, evx, evy, evz = _velocity_pid(p, s, vsx, vsy, vsz, vx, vy, vz, fax, fay, faz, dt)
    ax, ay, fz, sat_z, sat_xy = _thrust_vector(p, ax, ay, az)
    _velocity_integrators(p, s, vsx, vsy, vsz, evx, evy, evz, sat_z, sat_xy, dt)

    qw, qx, qy, qz, norm = _attitude_setpoint(ax, ay, fz, yaw_sp)
    q_sp = s.q_sp
    q_sp[0], q_sp[1], q_sp[2], q_sp[3] = qw, qx, qy, qz
    s.thrust_sp = p.mass * norm


@numba.njit(cache=True, inline="always")
def _reduced_attitude(w, x, y, z, dw, dx, dy, dz):  # pragma: no cover - jitted
    """PX4's reduced attitude setpoint: q turned the shortest way to align its body z with qd's.

    Falls back to qd itself where that turn is undefined (body z axes opposite) or close
    to a half turn about x or y.
    """
    ezx, ezy, ezz = 2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)
    edx, edy, edz = 2.0 * (dx * dz + dw * dy), 2.0 * (dy * dz - dw * dx), 1.0 - 2.0 * (dx * dx + dy * dy)
    crx = ezy * edz - ezz * edy
    cry = ezz * edx - ezx * edz
    crz = ezx * edy - ezy * edx
    dot = ezx * edx + ezy * edy + ezz * edz
    use_full = False
    a0 = a1 = a2 = a3 = 0.0
    if math.sqrt(crx * crx + cry * cry + crz * crz) < 1e-5 and dot < 0.0:
        use_full = True
    else:
        a0 = dot + math.sqrt((ezx * ezx + ezy * ezy + ezz * ezz) * (edx * edx + edy * edy + edz * edz))
        na = math.sqrt(a0 * a0 + crx * crx + cry * cry + crz * crz)
        a0, a1, a2, a3 = a0 / na, crx / na, cry / na, crz / na
        if abs(a1) > 1.0 - 1e-5 or abs(a2) > 1.0 - 1e-5:
            use_full = True
    if use_full:
        return dw, dx, dy, dz
    # red = a * q
    rw = a0 * w - a1 * x - a2 * y - a3 * z
    rx = a0 * x + a1 * w + a2 * z - a3 * y
    ry = a0 * y + a2 * w + a3 * x - a1 * z
    rz = a0 * z + a3 * w + a1 * y - a2 * x
    return rw, rx, ry, rz


@numba.njit(cache=True, inline="always")
def _attitude_error(w, x, y, z, dw, dx, dy, dz, yaw_weight):  # pragma: no cover - jitted
    """Vector part of the attitude error quaternion from q to qd, yaw weighted (PX4 style).

    The reduced attitude (thrust axis) is reached first; of the remaining turn about body
    z only the fraction `yaw_weight` is asked for.
    """
    rw, rx, ry, rz = _reduced_attitude(w, x, y, z, dw, dx, dy, dz)
    # mix = conj(red) * qd
    mw = rw * dw + rx * dx + ry * dy + rz * dz
    mz = rw * dz - rz * dw - rx * dy + ry * dx
    if mw < 0.0:
        mw, mz = -mw, -mz
    mw = _clip(mw, -1.0, 1.0)
    mz = _clip(mz, -1.0, 1.0)
    cw, cz = math.cos(yaw_weight * math.acos(mw)), math.sin(yaw_weight * math.asin(mz))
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
    return ex, ey, ez


@numba.njit(cache=True, inline="always")
def _rate_setpoint(p, ex, ey, ez):  # pragma: no cover - jitted
    """Attitude P: body-rate setpoint from the error quaternion's vector part, within rate_max."""
    kp, lim = p.att_p, p.rate_max
    spx = _clip(kp[0] * 2.0 * ex, -lim[0], lim[0])
    spy = _clip(kp[1] * 2.0 * ey, -lim[1], lim[1])
    spz = _clip(kp[2] * 2.0 * ez, -lim[2], lim[2])
    return spx, spy, spz


@numba.njit(cache=True, inline="always")
def _rate_pid(p, s, spx, spy, spz, ox, oy, oz):  # pragma: no cover - jitted
    """Body-rate PID (D on the measurement) times the inertia, plus the gyroscopic term.

    Returns the body torque; updates `rate_prev` and the integrators, which stop in the
    direction the last mixer run could not deliver (`sat`).
    """
    dt = p.dt_in
    erx, ery, erz = spx - ox, spy - oy, spz - oz
    prev = s.rate_prev
    dox = (ox - prev[0]) / dt
    doy = (oy - prev[1]) / dt
    doz = (oz - prev[2]) / dt
    prev[0], prev[1], prev[2] = ox, oy, oz
    kp, kd, ri = p.rate_p, p.rate_d, s.rate_int
    alx = kp[0] * erx + ri[0] - kd[0] * dox
    aly = kp[1] * ery + ri[1] - kd[1] * doy
    alz = kp[2] * erz + ri[2] - kd[2] * doz
    jx, jy, jz = p.inertia[0], p.inertia[1], p.inertia[2]
    tqx = jx * alx + (oy * jz * oz - oz * jy * oy)
    tqy = jy * aly + (oz * jx * ox - ox * jz * oz)
    tqz = jz * alz + (ox * jy * oy - oy * jx * ox)
    for j in range(3):
        e = erx if j == 0 else (ery if j == 1 else erz)
        sat = s.sat[j]
        if not ((sat > 0.0 and e > 0.0) or (sat < 0.0 and e < 0.0)):
            lim = p.rate_int_lim[j]
            ri[j] = _clip(ri[j] + p.rate_i[j] * e * dt, -lim, lim)
    return tqx, tqy, tqz


@numba.njit(cache=True, inline="always")
def _mix(p, s, thrust, tqx, tqy, tqz, out, i):  # pragma: no cover - jitted
    """Mixer: rotor thrusts into out[i] for collective `thrust` and body torque (tqx, tqy, tqz).

    Collective and roll/pitch first, yaw last; records in `sat` which torque axes it cut.
    """
    a = p.ainv
    fmax = p.rotor_max
    dmax = -1e300
    dmin = 1e300
    for r in range(4):
        dr = a[r, 1] * tqx + a[r, 2] * tqy
        dmax = max(dmax, dr)
        dmin = min(dmin, dr)
    span = dmax - dmin
    sat_x = sat_y = sat_yaw = 0.0
    if span > fmax:  # roll/pitch alone do not fit: scale them down
        k = fmax / span
        sat_x, sat_y = _sign(tqx), _sign(tqy)
        tqx, tqy = tqx * k, tqy * k
    # shift the collective only as far as roll/pitch need to fit
    lower = -1e300
    upper = 1e300
    for r in range(4):
        c = a[r, 0] * thrust + a[r, 1] * tqx + a[r, 2] * tqy
        lower = max(lower, (0.0 - c) / a[r, 0])
        upper = min(upper, (fmax - c) / a[r, 0])
    if lower <= upper:
        shift = min(max(0.0, lower), upper)
    else:
        shift = 0.5 * (lower + upper)
    thrust += shift
    # yaw: scaled to what fits around the others
    scale = 1.0
    for r in range(4):
        b = a[r, 0] * thrust + a[r, 1] * tqx + a[r, 2] * tqy
        yr = a[r, 3] * tqz
        if yr > 0.0:
            scale = min(scale, (fmax - b) / yr)
        elif yr < 0.0:
            scale = min(scale, (0.0 - b) / yr)
    scale = max(scale, 0.0)
    if scale < 1.0:
        sat_yaw = _sign(tqz)
    for r in range(4):
        b = a[r, 0] * thrust + a[r, 1] * tqx + a[r, 2] * tqy
        out[i, r] = _clip(b + scale * a[r, 3] * tqz, 0.0, fmax)
    s.sat[0], s.sat[1], s.sat[2] = sat_x, sat_y, sat_yaw


@numba.njit(cache=True)
def _inner(p, s, qpos, qvel, i, out):  # pragma: no cover - jitted
    """Attitude, body-rate loops and mixer for drone i (state record `s`); writes out[i]."""
    if s.mode == MODE_OFF:
        for r in range(4):
            out[i, r] = 0.0
        return
    w, x, y, z = qpos[i, 3], qpos[i, 4], qpos[i, 5], qpos[i, 6]
    nq = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / nq, x / nq, y / nq, z / nq
    qd = s.q_sp
    ex, ey, ez = _attitude_error(w, x, y, z, qd[0], qd[1], qd[2], qd[3], p.yaw_weight)
    spx, spy, spz = _rate_setpoint(p, ex, ey, ez)
    tqx, tqy, tqz = _rate_pid(p, s, spx, spy, spz, qvel[i, 3], qvel[i, 4], qvel[i, 5])
    _mix(p, s, s.thrust_sp, tqx, tqy, tqz, out, i)


@numba.njit(cache=True)
def _row_finite(qpos, qvel, i):  # pragma: no cover - jitted
    for k in range(7):
        if not math.isfinite(qpos[i, k]):
            return False
    for k in range(6):
        if not math.isfinite(qvel[i, k]):
            return False
    return True


def as_words(records: np.ndarray) -> np.ndarray:
    """The bytes of a C-contiguous `PARAMS` or `STATE` array as a flat float64 array (a view).

    The kernel takes its records in this form and views them back as records itself:
    numba dispatches a call on plain float arrays on its fast path, while each structured
    array argument would add about 0.1 us to every call, some 4 % of a physics step for
    one drone.
    """
    return records.reshape(-1).view(np.float64)


@numba.njit(cache=True)
def cascade_step(step_index, qpos, qvel, params, state, out):  # pragma: no cover - jitted
    """One physics step of the whole swarm: outer loops if due, inner loops if due.

    params: `as_words` of the (1,) `PARAMS` array; state: `as_words` of the (n,) `STATE`
    array; out: (n, 4) rotor thrusts, N.
    """
    p = params.view(PARAMS)[0]
    S = state.view(STATE)
    if step_index % p.div_in != 0:
        return
    do_outer = step_index % p.div_out == 0
    for i in range(qpos.shape[0]):
        if not _row_finite(qpos, qvel, i):
            for r in range(4):
                out[i, r] = np.nan
            continue
        s = S[i]
        if do_outer:
            _outer(p, s, qpos, qvel, i)
        _inner(p, s, qpos, qvel, i, out)


@numba.njit(cache=True)
def attitude_step(step_index, qpos, qvel, params, state, out):  # pragma: no cover - jitted
    """The inner loops alone (attitude P, body-rate PID, mixer), if due, toward each drone's
    `q_sp` and `thrust_sp` as set by the caller: an attitude + collective thrust command.

    Arguments as `cascade_step`'s; the outer loops never run, so nothing overwrites the setpoints.
    """
    p = params.view(PARAMS)[0]
    S = state.view(STATE)
    if step_index % p.div_in != 0:
        return
    for i in range(qpos.shape[0]):
        if not _row_finite(qpos, qvel, i):
            for r in range(4):
                out[i, r] = np.nan
            continue
        _inner(p, S[i], qpos, qvel, i, out)


@numba.njit(cache=True)
def cascade_fly(first_step, steps, qpos, qvel, params, state, out, rotor_qpos, rotor_qvel, xfrc, rotors, const,
                fault, air, airy, mj_step, model, data, ncon):  # pragma: no cover - jitted
    """Up to `steps` physics steps of `cascade_step`, the rotors and MuJoCo, from step
    `first_step` on; returns how many ran. It stops early after a step that leaves contacts,
    and before a step that needs the air's next block of noise (`urbansim.stepping`).
    qpos, qvel: what the controller reads (the estimate or the truth); the arguments from
    `rotor_qpos` on are `PhysicsStepper.arguments`."""
    for k in range(steps):
        if not physics_ready(air, airy):
            return k
        cascade_step(first_step + k, qpos, qvel, params, state, out)
        if physics_step(out, rotor_qpos, rotor_qvel, xfrc, rotors, const, fault, air, airy, mj_step, model, data,
                        ncon) > 0:
            return k + 1
    return steps


_NO_YAW = np.zeros(0)


@numba.njit(cache=True)
def _nonfinite_targets(pos, vel, acc, yaw, bad):  # pragma: no cover - jitted
    """bad[i]: drone i's target row (position, velocity, acceleration, and yaw where `yaw`
    is not empty) holds a value that is not finite; returns whether any does."""
    anything = False
    for i in range(pos.shape[0]):
        ok = True
        for k in range(3):
            ok = ok and math.isfinite(pos[i, k]) and math.isfinite(vel[i, k]) and math.isfinite(acc[i, k])
        if yaw.shape[0]:
            ok = ok and math.isfinite(yaw[i])
        bad[i] = not ok
        anything = anything or not ok
    return anything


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
        self._params = np.zeros(1, PARAMS)
        self._state = np.zeros(0, STATE)
        self._params_words = as_words(self._params)
        self._state_words = as_words(self._state)
        self._out = np.zeros((0, 4))
        self.nonfinite_targets = np.zeros(0, dtype=np.int64)  # per drone: target rows replaced by a hold
        self._warned_nonfinite = np.zeros(0, dtype=bool)

    # -- protocol ---------------------------------------------------------------------------
    def reset(self, vehicle: VehicleParams, timestep: float, qpos: np.ndarray, qvel: np.ndarray) -> None:
        """Bind to n = qpos.shape[0] drones of `vehicle` stepped every `timestep` s; clear all loop state.

        `qpos` (n, 7) and `qvel` (n, 6) are the live state views: the targets start where
        each drone is now, and `hover` / `land` later capture the position from `qpos`.
        """
        n = qpos.shape[0]
        if qpos.shape != (n, 7) or qvel.shape != (n, 6):
            raise ValueError(f"qpos must be (n, 7) and qvel (n, 6), got {qpos.shape} and {qvel.shape}")
        params = pack_params(self.gains, vehicle, timestep)
        self._n = n
        self._timestep = timestep
        self._qpos = qpos
        s = np.zeros(n, STATE)
        pos = np.asarray(qpos[:, :3], dtype=float)
        yaw = yaw_of(qpos[:, 3:7])
        s["target_pos"] = pos
        s["target_yaw"] = yaw
        s["hold_pos"] = pos
        s["hold_yaw"] = yaw
        s["mode"] = MODE_TRACK
        s["vel_prev"] = qvel[:, :3]
        s["rate_prev"] = qvel[:, 3:6]
        s["q_sp"][:, 0] = np.cos(yaw / 2)
        s["q_sp"][:, 3] = np.sin(yaw / 2)
        s["thrust_sp"] = vehicle.weight
        self._params, self._state = params, s
        self._params_words, self._state_words = as_words(params), as_words(s)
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
        bad = np.empty(n, dtype=np.bool_)
        any_bad = _nonfinite_targets(pos, vel, acc, yaw if yaw is not None else _NO_YAW, bad)
        if any_bad:
            self._hold_bad(bad, pos, vel, acc)
        if self.guard is not None:
            pos, clipped = self.guard.apply(pos)
            if clipped.any():  # a moved target is a hold point: drop the feed-forward there
                vel[clipped] = 0.0
                acc[clipped] = 0.0
        s = self.state
        s["target_pos"] = pos
        s["target_vel"] = vel
        s["target_acc"] = acc
        s["target_age"] = 0.0
        if yaw is not None:
            if any_bad:
                good = ~bad
                s["target_yaw"][good] = yaw[good]
            else:
                s["target_yaw"] = yaw

    def step(self, step_index: int, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        """(n, 4) rotor thrust commands, N; the returned array is reused on every call."""
        cascade_step(step_index, qpos, qvel, self._params_words, self._state_words, self._out)
        return self._out

    def fly(self, first_step: int, steps: int, qpos: np.ndarray, qvel: np.ndarray, physics: PhysicsStepper) -> int:
        """`step` then the physics step, `steps` times in one compiled call (the same flight
        as the Python loop, bit for bit); returns the steps flown, fewer where one left
        contacts or the air needs new noise (`urbansim.stepping`)."""
        return cascade_fly(first_step, steps, qpos, qvel, self._params_words, self._state_words, self._out,
                           *physics.arguments)

    def step_attitude(self, step_index: int, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        """`step` with the inner loops only, toward `state["q_sp"]` and `state["thrust_sp"]` as
        the caller set them (an attitude + collective thrust command); (n, 4) N, reused."""
        attitude_step(step_index, qpos, qvel, self._params_words, self._state_words, self._out)
        return self._out

    @property
    def params(self) -> np.ndarray:
        """The (1,) `PARAMS` record the loops read (derived from the gains and vehicle at reset)."""
        return self._params

    @property
    def state(self) -> np.ndarray:
        """The (n,) `STATE` records, one per drone; write fields in place (`state["mode"][i] = ...`)."""
        return self._state

    # -- commands ---------------------------------------------------------------------------
    def hover(self, mask: np.ndarray | None = None) -> None:
        """Hold the drones in `mask` (all if None) at their current position and heading."""
        m = self._mask(mask)
        self._capture(m)
        self.state["mode"][m] = MODE_HOVER

    def land(self, mask: np.ndarray | None = None) -> None:
        """Descend at `land_speed` over the current x, y; cut the rotors below `land_cut_height`."""
        m = self._mask(mask)
        mode = self.state["mode"]
        self._capture(m & (mode != MODE_LAND))
        mode[m & (mode != MODE_OFF)] = MODE_LAND

    def track(self, mask: np.ndarray | None = None) -> None:
        """Hand the drones in `mask` back to the planner's targets (also restarts landed ones)."""
        m = self._mask(mask)
        self.state["mode"][m] = MODE_TRACK

    @property
    def modes(self) -> list[str]:
        """Each drone's mode: 'track', 'hover', 'land' or 'off'."""
        return [MODE_NAMES[int(v)] for v in self.state["mode"]]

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
        self.state["hold_pos"][m] = self._qpos[m, :3]
        self.state["hold_yaw"][m] = yaw_of(self._qpos[m, 3:7])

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
