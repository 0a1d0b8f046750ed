"""The one owner of every quantity a mission's parts share.

A mission's planner, camera, metrics, controller guard and start poses must agree on the
tick, the physics timestep, the sensing altitude and its band, the tilt limit, the
camera's field of view and offset, the vehicle's size and limits, and the map. Each of
those lives here once, in a `MissionSpec`; every part is built from the spec and keeps no
default of its own for any of them, so setting a value once changes every part that uses
it.

Footprint convention: the camera sits at the body position plus R @ (0, 0, offset)
(offset -0.16 m for the bundled quadrotor, read from `assets/quadrotor.xml`). While
observing, its footprint is the ground disc right under the camera of radius
h tan(fov / 2), h the camera's height above the ground. At the sensing altitude the
camera is `altitude + camera_offset` high, so the footprint the planners space their
lanes with is `footprint_radius = (altitude + camera_offset) tan(fov / 2)`, the radius
the camera really sees at the sensing altitude.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from urbansim import defaults
from urbansim.city import City
from urbansim.config import Config, param, require
from urbansim.disturbance import DisturbanceSpec
from urbansim.vehicle import QUADROTOR_XML, VehicleParams

MAX_STEPS_PER_TICK = 10_000  # physics steps in one tick; more is a typo, not a mission


@dataclass(frozen=True)
class FlightLimits(Config):
    """What planners may assume of the flight controller: it never flies harder than this.

    In a mission these come from the gains the controller flies with
    (`controllers.ControllerGains.flight_limits`); the defaults are those of the shipped
    gains' defaults.
    """

    u_max: float = param(defaults.U_MAX, "m/s", low=0.0, low_open=True, high=30.0,
                         doc="horizontal cruise speed, the most the controller asks for")
    climb_rate: float = param(defaults.CLIMB_RATE, "m/s", low=0.0, low_open=True, high=20.0,
                              doc="the controller's climb-rate limit")
    descent_rate: float = param(defaults.DESCENT_RATE, "m/s", low=0.0, low_open=True, high=20.0,
                                doc="the controller's descent-rate limit")
    brake_accel: float = param(defaults.BRAKE_MARGIN * defaults.XY_ACCEL, "m/s^2", low=0.0, low_open=True,
                               high=20.0, doc="deceleration planners assume when a drone must stop")


@dataclass(frozen=True)
class SensingSpec(Config):
    """When and what the downward camera sees. Angles in degrees, lengths in metres."""

    altitude: float = param(defaults.SENSING_ALTITUDE, "m", low=1.0, high=100.0,
                            doc="sensing altitude h~: drones fly and observe at this body height")
    band: float = param(defaults.SENSING_BAND, "m", low=0.0, high=5.0,
                        doc="a drone observes while |z - altitude| <= band")
    max_tilt_deg: float = param(defaults.SENSING_MAX_TILT_DEG, "deg", low=0.0, high=90.0,
                                doc="a drone observes while its camera is at most this far from level")
    fov_deg: float = param(defaults.CAMERA_FOV_DEG, "deg", low=0.0, high=170.0, low_open=True,
                           doc="camera field of view: footprint radius = camera height x tan(fov/2)")

    def check(self) -> None:
        require(self.altitude - self.band > 0.5, "band",
                f"altitude - band must stay above 0.5 m (the drone must fly clear of the ground); "
                f"altitude {self.altitude:g} m, band {self.band:g} m")


@dataclass(frozen=True)
class MissionSpec(Config):
    """Everything the parts of one mission share; build every part from one of these.

    `city` is the map, `sensing` the camera's rules, `limits` the controller's capability,
    `vehicle` the quadrotor (read from `vehicle_xml`), `disturbance` the air and the
    estimator (`urbansim.disturbance`). The scalar accessors below are the
    names the parts read. A spec validates itself when made.
    """

    city: City = param(kind="any", doc="the map")
    tick: float = param(defaults.TICK, "s", low=0.0, low_open=True, high=60.0,
                        doc="one planner, sensor and metric step (a whole number of physics steps)")
    timestep: float = param(defaults.PHYSICS_TIMESTEP, "s", low=1e-5, high=0.1, doc="one physics step")
    sensing: SensingSpec = param(default_factory=SensingSpec, kind="any", doc="the camera's rules")
    clearance: float = param(defaults.ROOF_CLEARANCE, "m", low=0.5, high=50.0,
                             doc="height kept above a roof while crossing it")
    edge_margin: float = param(defaults.EDGE_MARGIN, "m", low=0.0, high=100.0,
                               doc="targets stay this far inside the map")
    limits: FlightLimits = param(default_factory=FlightLimits, kind="any", doc="the controller's capability")
    vehicle_xml: str = param(str(QUADROTOR_XML), doc="the quadrotor MJCF file")
    disturbance: DisturbanceSpec = param(default_factory=DisturbanceSpec, kind="any",
                                         doc="wind, turbulence, gusts, estimation noise, downwash, ground effect "
                                             "(all off by default)")

    def __post_init__(self) -> None:
        self.validate()
        # read once: the file may be a temporary one (a tuning variant of the vehicle)
        object.__setattr__(self, "_vehicle", VehicleParams.from_mjcf(self.vehicle_xml))

    def check(self) -> None:
        if not isinstance(self.city, City):
            raise TypeError(f"MissionSpec.city must be a City, got {type(self.city).__name__}")
        self.sensing.validate()
        self.limits.validate()
        if not isinstance(self.disturbance, DisturbanceSpec):
            raise TypeError(f"MissionSpec.disturbance must be a DisturbanceSpec, got {type(self.disturbance).__name__}")
        self.disturbance.validate()
        steps_per_tick(self.tick, self.timestep)
        l1, l2 = self.city.extent
        require(self.edge_margin < min(l1, l2) / 2, "edge_margin",
                f"must be below half the map's shorter side ({min(l1, l2) / 2:g} m), got {self.edge_margin:g}")
        offset = VehicleParams.from_mjcf(self.vehicle_xml).camera_offset
        require(self.altitude + offset > 0.0, "altitude",
                f"puts the camera at or below the ground: altitude {self.altitude:g} m with the camera "
                f"{-offset:g} m below the body")

    # -- the vehicle -----------------------------------------------------------------------
    @property
    def vehicle(self) -> VehicleParams:
        """The quadrotor's constants, read from `vehicle_xml` when the spec was made."""
        return self._vehicle  # type: ignore[attr-defined]

    @property
    def half_width(self) -> float:
        """m, centre to face of the body's collision box (the larger horizontal half extent)."""
        hx, hy, _ = self.vehicle.half_size
        return max(hx, hy)

    @property
    def half_diagonal(self) -> float:
        """m, centre to a corner of the body, horizontally."""
        hx, hy, _ = self.vehicle.half_size
        return math.hypot(hx, hy)

    @property
    def camera_offset(self) -> float:
        """m along body z from the body origin to the camera (negative: below)."""
        return self.vehicle.camera_offset

    # -- timing ----------------------------------------------------------------------------
    @property
    def steps_per_tick(self) -> int:
        return steps_per_tick(self.tick, self.timestep)

    # -- sensing ---------------------------------------------------------------------------
    @property
    def altitude(self) -> float:
        return self.sensing.altitude

    @property
    def band(self) -> float:
        return self.sensing.band

    @property
    def tan_half_fov(self) -> float:
        return math.tan(math.radians(self.sensing.fov_deg) / 2)

    @property
    def footprint_radius(self) -> float:
        """m, the ground disc the camera sees from a hover at the sensing altitude."""
        return (self.altitude + self.camera_offset) * self.tan_half_fov

    @property
    def above_band(self) -> float:
        """m, a body above this height is above the sensing band."""
        return self.altitude + self.band

    # -- flight ----------------------------------------------------------------------------
    @property
    def u_max(self) -> float:
        return self.limits.u_max

    @property
    def climb_rate(self) -> float:
        return self.limits.climb_rate

    @property
    def descent_rate(self) -> float:
        return self.limits.descent_rate

    @property
    def brake_accel(self) -> float:
        return self.limits.brake_accel

    def stop_distance(self, speed: float) -> float:
        """Distance (m) a drone at `speed` needs to stop, with latency and a margin."""
        return stop_distance(speed, self.brake_accel)

    @property
    def map_box(self) -> tuple[float, float, float, float]:
        """(x0, y0, x1, y1) m: where targets may lie, `edge_margin` inside the map."""
        l1, l2 = self.city.extent
        m = self.edge_margin
        return (m, m, l1 - m, l2 - m)


def steps_per_tick(tick: float, timestep: float) -> int:
    """Physics steps in one tick of `tick` s; the tick must be a whole number of them."""
    require(isinstance(tick, (int, float)) and math.isfinite(tick) and tick > 0, "tick",
            f"must be a duration > 0 s, got {tick!r}")
    steps = tick / timestep
    k = round(steps)
    require(1 <= k <= MAX_STEPS_PER_TICK and abs(steps - k) <= 1e-9 * max(1.0, steps), "tick",
            f"must be a whole number (1 to {MAX_STEPS_PER_TICK}) of physics steps of {timestep:g} s, "
            f"got {tick:g} s ({steps:.6g} steps)")
    return int(k)


LATENCY = 0.2      # s, controller reaction folded into the stop distance
STOP_MARGIN = 0.6  # m, one tick of travel plus a sample spacing


def stop_distance(speed: float, brake_accel: float) -> float:
    """Distance (m) a drone at `speed` needs to stop braking at `brake_accel`, with latency and a margin."""
    return speed * speed / (2.0 * brake_accel) + speed * LATENCY + STOP_MARGIN
