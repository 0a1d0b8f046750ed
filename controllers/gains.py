"""Gains and limits of the cascade flight controller, and their TOML file.

Gains are named PX4 style, by loop and axis (`xy_vel_p` is MPC_XY_VEL_P_ACC, `rollrate_p`
is MC_ROLLRATE_P, ...). Units differ from PX4 where PX4 normalises: the velocity loop
outputs an acceleration (m/s^2) and the rate loop an angular acceleration (rad/s^2) that
the controller multiplies by the vehicle's inertia, so the gains carry over between
vehicles of similar agility.

The TOML file groups the fields in sections (`[position]`, `[velocity]`, ...); a key must
sit in its own section. `load_gains` rejects unknown keys and bad values with a
`ConfigError` naming `section.key` and the allowed range; a missing key takes the
default below.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import tomli_w

from urbansim import defaults
from urbansim.atomic import write_atomic
from urbansim.config import Config, param
from urbansim.defaults import BRAKE_MARGIN
from urbansim.errors import ConfigError
from urbansim.limits import load_toml
from urbansim.spec import FlightLimits

GAINS_TOML = Path(__file__).resolve().parent.parent / "assets" / "gains.toml"

INF = math.inf


def _g(section: str, default: float, unit: str, low: float, high: float = INF,
       low_open: bool = False, high_open: bool = False, doc: str = "") -> Any:
    """A gain field: `urbansim.config.param` with its TOML section."""
    return param(float(default), unit, low=low, high=None if high == INF else high, low_open=low_open,
                 high_open=high_open, doc=doc, section=section)


@dataclass(frozen=True)
class ControllerGains(Config):
    """Every number the cascade controller uses; SI units unless the name says deg."""

    # -- loop rates -----------------------------------------------------------------------
    outer_hz: float = _g("rates", 50.0, "Hz", 0.0, low_open=True,
                         doc="position, velocity and attitude-setpoint loops")
    inner_hz: float = _g("rates", 250.0, "Hz", 200.0, doc="attitude, body-rate loops and mixer")
    # -- position: P, shaped into a velocity setpoint ---------------------------------------
    xy_p: float = _g("position", 2.3, "1/s", 0.0, low_open=True, doc="horizontal position P (MPC_XY_P)")
    z_p: float = _g("position", 4.0, "1/s", 0.0, low_open=True, doc="vertical position P (MPC_Z_P)")
    xy_acc: float = _g("position", defaults.XY_ACCEL, "m/s^2", 0.0, 20.0, low_open=True,
                       doc="horizontal braking used to shape the approach: v <= sqrt(2 a |e|)")
    z_acc: float = _g("position", 4.5, "m/s^2", 0.0, 20.0, low_open=True,
                      doc="vertical braking used to shape the approach: v <= sqrt(2 a |e|)")
    xy_jerk: float = _g("position", 40.0, "m/s^3", 0.0, 1000.0, low_open=True,
                        doc="horizontal jerk limit of the shaped approach (MPC_JERK_MAX)")
    z_jerk: float = _g("position", 40.0, "m/s^3", 0.0, 1000.0, low_open=True,
                       doc="vertical jerk limit of the shaped approach")
    target_horizon: float = _g("position", 0.5, "s", 0.0, 10.0,
                               doc="a target is followed on along its velocity and acceleration "
                                   "for this long after set_targets, then held")
    # -- velocity: PID with reference velocity and acceleration feed-forward ----------------
    xy_vel_p: float = _g("velocity", 3.0, "1/s", 0.0, low_open=True, doc="MPC_XY_VEL_P_ACC")
    xy_vel_i: float = _g("velocity", 0.2, "1/s^2", 0.0, doc="MPC_XY_VEL_I_ACC")
    xy_vel_d: float = _g("velocity", 0.1, "-", 0.0, doc="MPC_XY_VEL_D_ACC, on the measured velocity")
    z_vel_p: float = _g("velocity", 2.0, "1/s", 0.0, low_open=True, doc="MPC_Z_VEL_P_ACC")
    z_vel_i: float = _g("velocity", 2.0, "1/s^2", 0.0, doc="MPC_Z_VEL_I_ACC")
    z_vel_d: float = _g("velocity", 0.0, "-", 0.0, doc="MPC_Z_VEL_D_ACC, on the measured velocity")
    xy_vel_i_speed: float = _g("velocity", 1.0, "m/s", 0.0, 30.0,
                               doc="xy_vel_i applies only while the velocity setpoint (vertical part "
                                   "included) is at most this (near a held setpoint)")
    xy_vel_i_error: float = _g("velocity", 1.0, "m/s", 0.0, 30.0,
                               doc="... and the horizontal velocity error at most this")
    xy_vel_i_track: float | None = param(None, "1/s^2", low=0.0, optional=True, kind="float", section="velocity",
                                         doc="horizontal velocity integrator gain outside those (tracking); "
                                             "none (left out of the file): xy_vel_i, no schedule")
    # -- attitude: quaternion-error P -------------------------------------------------------
    roll_p: float = _g("attitude", 10.0, "1/s", 0.0, low_open=True, doc="MC_ROLL_P")
    pitch_p: float = _g("attitude", 10.0, "1/s", 0.0, low_open=True, doc="MC_PITCH_P")
    yaw_p: float = _g("attitude", 5.0, "1/s", 0.0, low_open=True, doc="MC_YAW_P")
    yaw_weight: float = _g("attitude", 0.4, "-", 0.0, 1.0, low_open=True,
                           doc="MC_YAW_WEIGHT: share of the yaw error corrected with roll/pitch priority")
    # -- body rates: PID, output scaled by the inertia, plus the gyroscopic term -------------
    rollrate_p: float = _g("rate", 20.0, "1/s", 0.0, low_open=True, doc="MC_ROLLRATE_P")
    rollrate_i: float = _g("rate", 10.0, "1/s^2", 0.0, doc="MC_ROLLRATE_I")
    rollrate_d: float = _g("rate", 0.1, "-", 0.0, doc="MC_ROLLRATE_D, on the measured rate")
    pitchrate_p: float = _g("rate", 20.0, "1/s", 0.0, low_open=True, doc="MC_PITCHRATE_P")
    pitchrate_i: float = _g("rate", 10.0, "1/s^2", 0.0, doc="MC_PITCHRATE_I")
    pitchrate_d: float = _g("rate", 0.1, "-", 0.0, doc="MC_PITCHRATE_D, on the measured rate")
    yawrate_p: float = _g("rate", 6.0, "1/s", 0.0, low_open=True, doc="MC_YAWRATE_P")
    yawrate_i: float = _g("rate", 2.0, "1/s^2", 0.0, doc="MC_YAWRATE_I")
    yawrate_d: float = _g("rate", 0.0, "-", 0.0, doc="MC_YAWRATE_D, on the measured rate")
    # -- limits -----------------------------------------------------------------------------
    u_max: float = _g("limits", defaults.U_MAX, "m/s", 0.0, 30.0, low_open=True,
                      doc="horizontal cruise speed: most the position loop asks for (MPC_XY_CRUISE)")
    xy_vel_max: float = _g("limits", 5.0, "m/s", 0.0, 30.0, low_open=True,
                           doc="horizontal velocity setpoint limit, feed-forward included (MPC_XY_VEL_MAX)")
    climb_rate: float = _g("limits", defaults.CLIMB_RATE, "m/s", 0.0, 20.0, low_open=True, doc="MPC_Z_VEL_MAX_UP")
    descent_rate: float = _g("limits", defaults.DESCENT_RATE, "m/s", 0.0, 20.0, low_open=True, doc="MPC_Z_VEL_MAX_DN")
    max_tilt_deg: float = _g("limits", 30.0, "deg", 0.0, 80.0, low_open=True, doc="MPC_TILTMAX_AIR")
    max_roll_rate_deg: float = _g("limits", 220.0, "deg/s", 0.0, 2000.0, low_open=True, doc="MC_ROLLRATE_MAX")
    max_pitch_rate_deg: float = _g("limits", 220.0, "deg/s", 0.0, 2000.0, low_open=True, doc="MC_PITCHRATE_MAX")
    max_yaw_rate_deg: float = _g("limits", 120.0, "deg/s", 0.0, 2000.0, low_open=True, doc="MC_YAWRATE_MAX")
    thrust_min: float = _g("limits", 0.1, "of max thrust", 0.0, 1.0, high_open=True,
                           doc="collective thrust floor while flying (MPC_THR_MIN)")
    thrust_max: float = _g("limits", 1.0, "of max thrust", 0.0, 1.0, low_open=True,
                           doc="collective thrust ceiling (MPC_THR_MAX)")
    xy_vel_int_lim: float = _g("limits", 3.0, "m/s^2", 0.0, doc="velocity integrator clamp, per horizontal axis")
    z_vel_int_lim: float = _g("limits", 4.0, "m/s^2", 0.0, doc="velocity integrator clamp, vertical")
    rate_int_lim: float = _g("limits", 20.0, "rad/s^2", 0.0, doc="roll and pitch rate integrator clamp")
    yaw_rate_int_lim: float = _g("limits", 1.0, "rad/s^2", 0.0, doc="yaw rate integrator clamp")
    # -- landing ----------------------------------------------------------------------------
    land_speed: float = _g("land", 0.7, "m/s", 0.0, 20.0, low_open=True,
                           doc="descent rate of land(); at most descent_rate")
    land_cut_height: float = _g("land", 0.3, "m", 0.0, 10.0, low_open=True,
                                doc="body height above ground at which land() cuts the rotors")

    def check(self) -> None:
        if self.outer_hz > self.inner_hz:
            raise ConfigError("rates.outer_hz", f"must be <= rates.inner_hz = {self.inner_hz:g} Hz, "
                                                f"got {self.outer_hz:g}")
        if self.thrust_min >= self.thrust_max:
            raise ConfigError("limits.thrust_min", f"must be < limits.thrust_max = {self.thrust_max:g}, "
                                                   f"got {self.thrust_min:g}")
        if self.land_speed > self.descent_rate:
            raise ConfigError("land.land_speed", f"must be in (0, limits.descent_rate = {self.descent_rate:g}] m/s, "
                                                 f"got {self.land_speed:g}")
        if self.xy_vel_max < self.u_max:
            raise ConfigError("limits.xy_vel_max", f"must be >= limits.u_max = {self.u_max:g} m/s, "
                                                   f"got {self.xy_vel_max:g}")

    def flight_limits(self) -> FlightLimits:
        """What planners may assume of a controller flying these gains.

        Planners plan climbs, crossings and stops with these numbers; a controller that
        brakes or climbs more gently than they assume would fly its drones into walls, so
        stops are planned at `BRAKE_MARGIN` of the braking the position loop shapes with.
        """
        return FlightLimits(u_max=self.u_max, climb_rate=self.climb_rate, descent_rate=self.descent_rate,
                            brake_accel=round(BRAKE_MARGIN * self.xy_acc, 6))

    def divisors(self, timestep: float) -> tuple[int, int]:
        """Physics steps per outer and per inner loop update at `timestep` s.

        Both rates must divide the physics rate, and the inner rate the outer one, or the
        loops would drift against the physics clock.
        """
        physics_hz = 1.0 / timestep
        out = []
        for name, hz in (("rates.outer_hz", self.outer_hz), ("rates.inner_hz", self.inner_hz)):
            ratio = physics_hz / hz
            k = round(ratio)
            if k < 1 or abs(ratio - k) > 1e-9 * ratio:
                raise ConfigError(name, f"must divide the physics rate {physics_hz:g} Hz "
                                        f"(e.g. {physics_hz:g}, {physics_hz / 2:g}, {physics_hz / 5:g} Hz), "
                                        f"got {hz:g}")
            out.append(int(k))
        if out[0] % out[1]:
            raise ConfigError("rates.outer_hz", f"must be a whole fraction of rates.inner_hz = "
                                                f"{self.inner_hz:g} Hz, got {self.outer_hz:g}")
        return out[0], out[1]

    # -- dict / TOML ------------------------------------------------------------------------
    def to_sections(self) -> dict[str, dict[str, float]]:
        out: dict[str, dict[str, float]] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if value is not None:  # TOML has no none: an optional gain left out takes its default
                out.setdefault(f.metadata["section"], {})[f.name] = float(value)
        return out

    @property
    def xy_vel_i_tracking(self) -> float:
        """The horizontal velocity integrator gain the loops use outside the hold gate."""
        return self.xy_vel_i if self.xy_vel_i_track is None else self.xy_vel_i_track

    @classmethod
    def from_sections(cls, data: dict[str, Any], where: str = "gains") -> "ControllerGains":
        """Build from `{section: {key: value}}`; unknown sections or keys are errors."""
        by_section: dict[str, set[str]] = {}
        for f in fields(cls):
            by_section.setdefault(f.metadata["section"], set()).add(f.name)
        kwargs: dict[str, Any] = {}
        for section, table in data.items():
            if section not in by_section:
                raise ConfigError(f"{where}: [{section}]", f"unknown section; allowed: {sorted(by_section)}")
            if not isinstance(table, dict):
                raise ConfigError(f"{where}: [{section}]", "must be a table of key = number")
            for key, value in table.items():
                if key not in by_section[section]:
                    raise ConfigError(f"{section}.{key}",
                                      f"unknown key in {where}; allowed in [{section}]: {sorted(by_section[section])}")
                if isinstance(value, bool) or not isinstance(value, (int, float)):
                    raise ConfigError(f"{section}.{key}", f"must be a number, got {value!r}")
                kwargs[key] = float(value)
        return cls(**kwargs).validate()



def load_gains(path: str | Path | None = None) -> ControllerGains:
    """Read and validate a gains TOML file (default `assets/gains.toml`)."""
    path = Path(path) if path is not None else GAINS_TOML
    data = load_toml(path, "gains file")
    return ControllerGains.from_sections(data, where=str(path))


def save_gains(gains: ControllerGains, path: str | Path, header: str = "") -> None:
    """Write `gains` as TOML atomically (temporary file, then rename): never half a file.

    `header` lines are written first as `#` comments (say what produced the file).
    """
    gains.validate()
    path = Path(path)
    comment = "".join(f"# {line}".rstrip() + "\n" for line in header.splitlines()) if header else ""
    text = comment + ("\n" if comment else "") + tomli_w.dumps(gains.to_sections())
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, text)
