"""The cascade's math written plainly, one drone at a time, for checking the batched kernel.

`ReferenceController` runs exactly the loops of `controllers.cascade` (same order, same
saturations, same anti-windup, same mixer priorities) with small numpy vectors and named
fields, derived from `ControllerGains` and `VehicleParams` directly rather than from the
kernel's parameter record. It is slow (a Python loop over drones) and exists only so
a test can hold the batched controller to it; it is not meant for flying missions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controllers import cascade as c
from controllers.gains import ControllerGains
from urbansim.vehicle import GRAVITY, VehicleParams


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b of (w, x, y, z) quaternions."""
    aw, av = a[0], a[1:]
    bw, bv = b[0], b[1:]
    return np.concatenate([[aw * bw - av @ bv], aw * bv + bw * av + np.cross(av, bv)])


def quat_conj(q: np.ndarray) -> np.ndarray:
    return np.array([q[0], -q[1], -q[2], -q[3]])


def body_z(q: np.ndarray) -> np.ndarray:
    """Third column of the rotation matrix of unit quaternion q: the body z axis in world."""
    w, x, y, z = q
    return np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """Shepperd's method, canonical (w >= 0)."""
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = np.array([0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s])
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2]) * 2
        q = np.array([(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s])
    elif r[1, 1] > r[2, 2]:
        s = math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2]) * 2
        q = np.array([(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s])
    else:
        s = math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1]) * 2
        q = np.array([(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s])
    return -q if q[0] < 0 else q


def braking_speed(dist: float, acc: float, jerk: float) -> float:
    """Largest v with v^2 / (2 acc) + v acc / (2 jerk) <= dist."""
    b = acc * acc / jerk
    return 0.5 * (math.sqrt(b * b + 8.0 * acc * dist) - b)


def clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else (hi if x > hi else x)


@dataclass
class DroneLoops:
    """One drone's loop state; fields and units as in `controllers.cascade.STATE`, plus the last command."""

    target_pos: np.ndarray
    target_vel: np.ndarray
    target_acc: np.ndarray
    target_yaw: float
    hold_pos: np.ndarray
    hold_yaw: float
    mode: int
    vel_int: np.ndarray
    vel_prev: np.ndarray
    rate_int: np.ndarray
    rate_prev: np.ndarray
    q_sp: np.ndarray
    thrust_sp: float
    sat: np.ndarray
    corr: np.ndarray
    corr_acc: np.ndarray
    target_age: float
    command: np.ndarray

    @classmethod
    def from_record(cls, record: np.void, command: np.ndarray) -> "DroneLoops":
        """A copy of one `controllers.cascade.STATE` record and the drone's last command."""
        values = {name: np.array(record[name], dtype=float) if np.ndim(record[name]) else record[name].item()
                  for name in c.STATE.names}  # .item(): mode an int, the rest floats
        return cls(**values, command=np.array(command, dtype=float))

    def to_record(self) -> np.void:
        r = np.zeros(1, c.STATE)[0]
        for name in c.STATE.names:
            r[name] = getattr(self, name)
        return r


class ReferenceController:
    """Per-drone reference of `CascadeController.step` (same math, plain Python)."""

    def __init__(self, gains: ControllerGains, vehicle: VehicleParams, timestep: float,
                 drones: list[DroneLoops]) -> None:
        g = gains.validate()
        self.g = g
        self.vehicle = vehicle
        self.div_out, self.div_in = g.divisors(timestep)
        self.dt_out = self.div_out * timestep
        self.dt_in = self.div_in * timestep
        self.tan_tilt = math.tan(math.radians(g.max_tilt_deg))
        self.rate_max = np.radians([g.max_roll_rate_deg, g.max_pitch_rate_deg, g.max_yaw_rate_deg])
        max_specific = 4.0 * vehicle.max_rotor_thrust / vehicle.mass
        self.f_min = g.thrust_min * max_specific
        self.f_max = g.thrust_max * max_specific
        self.att_p = np.array([g.roll_p, g.pitch_p, g.yaw_p])
        self.rate_p = np.array([g.rollrate_p, g.pitchrate_p, g.yawrate_p])
        self.rate_i = np.array([g.rollrate_i, g.pitchrate_i, g.yawrate_i])
        self.rate_d = np.array([g.rollrate_d, g.pitchrate_d, g.yawrate_d])
        self.rate_int_lim = np.array([g.rate_int_lim, g.rate_int_lim, g.yaw_rate_int_lim])
        self.inertia = np.array(vehicle.inertia)
        self.rotor_max = vehicle.max_rotor_thrust
        self.ainv = np.linalg.inv(vehicle.allocation_matrix())
        self.drones = drones

    @classmethod
    def from_controller(cls, ctrl: c.CascadeController, vehicle: VehicleParams, timestep: float) -> "ReferenceController":
        """A reference holding a copy of `ctrl`'s current loop state and last command."""
        drones = [DroneLoops.from_record(ctrl.state[i], ctrl._out[i]) for i in range(ctrl.state.shape[0])]
        return cls(ctrl.gains, vehicle, timestep, drones)

    def state_table(self) -> np.ndarray:
        """Every drone's loop state as an (n,) `controllers.cascade.STATE` array."""
        return np.array([d.to_record() for d in self.drones], dtype=c.STATE)

    def commands(self) -> np.ndarray:
        return np.array([d.command for d in self.drones])

    def step(self, step_index: int, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        if step_index % self.div_in == 0:
            do_outer = step_index % self.div_out == 0
            for i, d in enumerate(self.drones):
                if not (np.isfinite(qpos[i]).all() and np.isfinite(qvel[i]).all()):
                    d.command = np.full(4, np.nan)
                    continue
                if do_outer:
                    self.outer(d, np.asarray(qpos[i], float), np.asarray(qvel[i], float))
                self.inner(d, np.asarray(qpos[i], float), np.asarray(qvel[i], float))
        return self.commands()

    # -- outer: position, velocity, thrust vector, attitude setpoint --------------------------
    def outer(self, d: DroneLoops, qpos: np.ndarray, qvel: np.ndarray) -> None:
        g = self.g
        age = d.target_age
        d.target_age = age + self.dt_out
        if d.mode == c.MODE_OFF:
            return
        p, v = qpos[:3], qvel[:3]
        v_ff, a_ff = np.zeros(3), np.zeros(3)
        descent = g.descent_rate
        if d.mode == c.MODE_TRACK:
            tau = min(age, g.target_horizon)
            ref = d.target_pos + d.target_vel * tau + d.target_acc * (0.5 * tau * tau)
            if age <= g.target_horizon:
                v_ff, a_ff = d.target_vel + d.target_acc * tau, d.target_acc.copy()
            yaw_sp = d.target_yaw
        elif d.mode == c.MODE_HOVER:
            ref, yaw_sp = d.hold_pos.copy(), d.hold_yaw
        else:
            if p[2] < g.land_cut_height:
                d.mode = c.MODE_OFF
                d.vel_int[:] = 0.0
                d.rate_int[:] = 0.0
                return
            ref = np.array([d.hold_pos[0], d.hold_pos[1], 0.0])
            descent = g.land_speed
            yaw_sp = d.hold_yaw

        # shaped position P: stop within |e| braking at acc, reached at jerk
        e = ref - p
        dist = math.sqrt(e[0] ** 2 + e[1] ** 2)
        corr = np.zeros(3)
        if dist > 0:
            speed = min(g.xy_p * dist, braking_speed(dist, g.xy_acc, g.xy_jerk), g.u_max)
            corr[:2] = speed * e[:2] / dist
        if e[2] != 0:
            corr[2] = math.copysign(min(g.z_p * abs(e[2]), braking_speed(abs(e[2]), g.z_acc, g.z_jerk)), e[2])
        corr[2] = clamp(corr[2], -descent, g.climb_rate)
        # jerk-limited following of that correction velocity; its acceleration fed forward
        dt = self.dt_out
        gap = corr - d.corr
        acc_sh = np.zeros(3)
        n_gap = math.sqrt(gap[0] ** 2 + gap[1] ** 2)
        if n_gap > 0:
            acc_sh[:2] = min(g.xy_acc, math.sqrt(2 * g.xy_jerk * n_gap)) * gap[:2] / n_gap
        change = acc_sh[:2] - d.corr_acc[:2]
        n_change = math.sqrt(change[0] ** 2 + change[1] ** 2)
        if n_change > g.xy_jerk * dt:
            change = change * (g.xy_jerk * dt) / n_change
        a_xy = d.corr_acc[:2] + change
        if a_xy @ gap[:2] > 0 and math.sqrt(a_xy @ a_xy) * dt >= n_gap:
            a_xy = gap[:2] / dt
        a_z = 0.0 if gap[2] == 0 else math.copysign(min(g.z_acc, math.sqrt(2 * g.z_jerk * abs(gap[2]))), gap[2])
        a_z = d.corr_acc[2] + clamp(a_z - d.corr_acc[2], -g.z_jerk * dt, g.z_jerk * dt)
        if a_z * gap[2] > 0 and abs(a_z) * dt >= abs(gap[2]):
            a_z = gap[2] / dt
        d.corr_acc = np.array([a_xy[0], a_xy[1], a_z])
        d.corr = d.corr + d.corr_acc * dt
        a_ff = a_ff + d.corr_acc
        wanted = v_ff + d.corr
        v_sp = wanted.copy()
        h = math.sqrt(v_sp[0] ** 2 + v_sp[1] ** 2)
        if h > g.xy_vel_max:
            v_sp[:2] = v_sp[:2] * (g.xy_vel_max / h)
        v_sp[2] = clamp(v_sp[2], -g.descent_rate, g.climb_rate)
        # no feed-forward past a clipped limit
        if (wanted[2] > g.climb_rate and a_ff[2] > 0) or (wanted[2] < -g.descent_rate and a_ff[2] < 0):
            a_ff[2] = 0.0
        if wanted[0] ** 2 + wanted[1] ** 2 > g.xy_vel_max ** 2:
            h = math.sqrt(v_sp[0] ** 2 + v_sp[1] ** 2)
            if h > 0:
                unit = v_sp[:2] / h
                along = float(a_ff[:2] @ unit)
                if along > 0:
                    a_ff[:2] = a_ff[:2] - along * unit

        # velocity PID
        ev = v_sp - v
        dv = (v - d.vel_prev) / dt
        d.vel_prev = v.copy()
        kp = np.array([g.xy_vel_p, g.xy_vel_p, g.z_vel_p])
        kd = np.array([g.xy_vel_d, g.xy_vel_d, g.z_vel_d])
        acc = a_ff + kp * ev + d.vel_int - kd * dv

        # thrust vector, vertical priority, tilt limit
        fz = acc[2] + GRAVITY
        sat_z = 0.0
        if fz > self.f_max:
            fz, sat_z = self.f_max, 1.0
        elif fz < self.f_min:
            fz, sat_z = self.f_min, -1.0
        h_lim = min(fz * self.tan_tilt, math.sqrt(max(self.f_max ** 2 - fz ** 2, 0.0)))
        h = math.sqrt(acc[0] ** 2 + acc[1] ** 2)
        sat_xy = h > h_lim
        if sat_xy:
            acc[:2] = acc[:2] * (h_lim / h)

        # anti-windup
        if not ((sat_z > 0 and ev[2] > 0) or (sat_z < 0 and ev[2] < 0)):
            d.vel_int[2] = clamp(d.vel_int[2] + g.z_vel_i * ev[2] * dt, -g.z_vel_int_lim, g.z_vel_int_lim)
        # the horizontal integrators run at xy_vel_i near a held setpoint (small velocity
        # setpoint, vertical included, and small horizontal error), at xy_vel_i_track elsewhere
        ki = g.xy_vel_i_tracking
        if (v_sp[0] ** 2 + v_sp[1] ** 2 + v_sp[2] ** 2 <= g.xy_vel_i_speed ** 2
                and ev[0] ** 2 + ev[1] ** 2 <= g.xy_vel_i_error ** 2):
            ki = g.xy_vel_i
        for k in range(2):
            if (not sat_xy) or ev[k] * d.vel_int[k] < 0:
                d.vel_int[k] = clamp(d.vel_int[k] + ki * ev[k] * dt, -g.xy_vel_int_lim, g.xy_vel_int_lim)

        # attitude setpoint
        f = np.array([acc[0], acc[1], fz])
        norm = math.sqrt(f @ f)
        bz = np.array([0.0, 0.0, 1.0]) if norm < 1e-9 else f / norm
        y_c = np.array([-math.sin(yaw_sp), math.cos(yaw_sp), 0.0])
        bx = np.cross(y_c, bz)
        bx = bx / math.sqrt(bx @ bx)
        by = np.cross(bz, bx)
        d.q_sp = matrix_to_quat(np.column_stack([bx, by, bz]))
        d.thrust_sp = self.vehicle.mass * norm

    # -- inner: attitude, rates, mixer --------------------------------------------------------
    def inner(self, d: DroneLoops, qpos: np.ndarray, qvel: np.ndarray) -> None:
        g = self.g
        if d.mode == c.MODE_OFF:
            d.command = np.zeros(4)
            return
        q = qpos[3:7] / math.sqrt(qpos[3:7] @ qpos[3:7])
        qd = d.q_sp.copy()
        e_z, e_zd = body_z(q), body_z(qd)
        cr = np.cross(e_z, e_zd)
        dot = float(e_z @ e_zd)
        full = False
        if math.sqrt(cr @ cr) < 1e-5 and dot < 0:
            full = True
        else:
            a = np.concatenate([[dot + math.sqrt((e_z @ e_z) * (e_zd @ e_zd))], cr])
            a = a / math.sqrt(a @ a)
            full = abs(a[1]) > 1 - 1e-5 or abs(a[2]) > 1 - 1e-5
        red = qd if full else quat_mul(a, q)
        mix = quat_mul(quat_conj(red), qd)
        if mix[0] < 0:
            mix = -mix
        mw, mz = clamp(mix[0], -1.0, 1.0), clamp(mix[3], -1.0, 1.0)
        yaw_part = np.array([math.cos(g.yaw_weight * math.acos(mw)), 0.0, 0.0, math.sin(g.yaw_weight * math.asin(mz))])
        qd2 = quat_mul(red, yaw_part)
        qe = quat_mul(quat_conj(q), qd2)
        if qe[0] < 0:
            qe = -qe
        rate_sp = np.clip(self.att_p * 2 * qe[1:], -self.rate_max, self.rate_max)

        # body-rate PID, inertia, gyroscopic term
        omega = qvel[3:6]
        er = rate_sp - omega
        d_omega = (omega - d.rate_prev) / self.dt_in
        d.rate_prev = omega.copy()
        alpha = self.rate_p * er + d.rate_int - self.rate_d * d_omega
        torque = self.inertia * alpha + np.cross(omega, self.inertia * omega)
        for k in range(3):
            s = d.sat[k]
            if not ((s > 0 and er[k] > 0) or (s < 0 and er[k] < 0)):
                d.rate_int[k] = clamp(d.rate_int[k] + self.rate_i[k] * er[k] * self.dt_in,
                                      -self.rate_int_lim[k], self.rate_int_lim[k])

        # mixer
        ainv, fmax = self.ainv, self.rotor_max
        thrust = d.thrust_sp
        tx, ty, tz = torque
        diff = ainv[:, 1] * tx + ainv[:, 2] * ty
        span = diff.max() - diff.min()
        sat = np.zeros(3)
        if span > fmax:
            sat[0], sat[1] = np.sign(tx), np.sign(ty)
            tx, ty = tx * fmax / span, ty * fmax / span
        base = ainv[:, 0] * thrust + ainv[:, 1] * tx + ainv[:, 2] * ty
        lower = float(np.max((0.0 - base) / ainv[:, 0]))
        upper = float(np.min((fmax - base) / ainv[:, 0]))
        shift = min(max(0.0, lower), upper) if lower <= upper else 0.5 * (lower + upper)
        thrust += shift
        base = ainv[:, 0] * thrust + ainv[:, 1] * tx + ainv[:, 2] * ty
        yaw = ainv[:, 3] * tz
        scale = 1.0
        for r in range(4):
            if yaw[r] > 0:
                scale = min(scale, (fmax - base[r]) / yaw[r])
            elif yaw[r] < 0:
                scale = min(scale, (0.0 - base[r]) / yaw[r])
        scale = max(scale, 0.0)
        if scale < 1.0:
            sat[2] = np.sign(tz)
        d.command = np.clip(base + scale * ainv[:, 3] * tz, 0.0, fmax)
        d.sat = sat
