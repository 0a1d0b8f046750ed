"""The air and the estimator: wind, Dryden turbulence, gusts, downwash, ground effect and
state-estimation noise, all seeded from the trial seed and all off by default.

`DisturbanceSpec` (held by `urbansim.spec.MissionSpec.disturbance`, so one owner decides
it for every part) says what is on; `AirModel` is built from it by `build_world` and
holds the per-drone state the rotor kernel (`urbansim.actuation`) advances every physics
step, in compiled code, over all drones. Randomness comes from a numpy Generator
derived from the trial seed, drawn a block (1 s of physics) at a time; nothing uses a
global RNG.

Models (SI; ENU world frame):

* **Mean wind**: `wind_speed` m/s toward `wind_direction_deg`, counter-clockwise from +x
  (east), horizontal, the same everywhere.
* **Dryden turbulence** (MIL-F-8785C section 3.7.2; MIL-HDBK-1797 appendix A, low-altitude
  form, h < 1000 ft): with h the height in ft (at least 10 ft) and W20 the wind speed at
  20 ft that names the intensity (light 15 kt, moderate 30 kt, severe 45 kt),
  sigma_w = 0.1 W20, sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4,
  L_w = h, L_u = L_v = h / (0.177 + 0.000823 h)^1.2. The spectra are Dryden's:
  u first order, H_u = sigma_u sqrt(2 L_u / (pi V)) / (1 + (L_u / V) s); v and w
  H = sigma sqrt(L / (pi V)) (1 + sqrt(3) (L / V) s) / (1 + (L / V) s)^2, u along the mean
  wind (x when calm), v across it, w up. The field is convected past the drones at
  V = max(wind_speed, DRYDEN_MIN_SPEED) (Taylor's frozen turbulence; a drone at rest in
  calm air still meets eddies at its patrol speed). h is the mission's sensing altitude
  (or `turbulence_height`); each drone flies through its own realisation.
  Discretisation: each filter advances once a frame (50 Hz, held between) and its
  white-noise gain is set so the discrete output's stationary variance is exactly sigma^2.
* **Discrete gusts** (MIL-F-8785C 3.7.3 "1 - cosine" shape): a gust of peak `gust_speed`
  over `gust_duration`, v(t) = v_m / 2 (1 - cos(2 pi t / d)), horizontal, along the mean
  wind (a random heading when calm); they arrive as a Poisson process with mean
  interval `gust_interval` and hit every drone at once (a gust front wider than the map).
  Sampled at the end of each frame's first physics step and held over the frame.
* All of the wind reaches the vehicle only through the hull's drag: the rotor kernel
  evaluates the quadratic face drag on the air-relative velocity v - wind, so drag,
  tilt and energy respond.
* **Ground effect** (Cheeseman and Bennett, "The effect of the ground on a helicopter
  rotor in forward flight", ARC R&M 3021, 1955; Leishman, Principles of Helicopter
  Aerodynamics, 2nd ed., eq. 5.96): T_IGE / T_OGE = 1 / (1 - (R / 4 z)^2) for each rotor
  at height z above the ground plane (roofs are not counted), R the rotor radius; the law
  is held at its value for z = GROUND_EFFECT_MIN_HEIGHT R below that height.
* **Downwash**: a drone whose body lies inside the cone below another (apex at the upper
  drone, radius DOWNWASH_APEX_RADIUS there, half-angle DOWNWASH_HALF_ANGLE_DEG) sits in
  its wake. The wake is a round turbulent jet (Pope, Turbulent Flows, 2000, sec. 5.1:
  centreline speed U_0 = B U_J D / x with B = 5.8, spreading rate 0.094, the cone edge at
  twice the half-velocity width, tan = 0.188) issuing at the far-wake speed of momentum
  theory, U_J = 2 v_h, v_h = sqrt(T / (2 rho A)), A the four rotors' area, D the
  contracted slipstream diameter (the rotors' equivalent diameter / sqrt 2). The lower
  drone meets that as an axial inflow w = U_J min(1, B D / dz). At the power it uses
  for its commanded thrust T_c in still air, momentum theory in axial climb (Leishman,
  sec. 2.8) gives it the thrust T = T_c / u, u the real root of u^3 - x u^2 = 1 with
  x = w / v_h(T_c). The strongest wake above counts; the upper drone is unaffected.
* **State estimation** (`estimation_noise`): the controller flies on an estimate, the
  truth plus a bias (a random walk) plus white noise, one physics step (4 ms) late as an
  estimator's output is. The errors (position, velocity, attitude and body rate) are
  drawn at the estimator's 50 Hz output rate and held over the frame's FRAME physics
  steps, while the truth under them moves every step. Defaults in `EstimationNoise`, from
  an RTK GNSS receiver fused with a MEMS IMU, drawn from a stream of their own (the wind
  is the same with the estimate noisy or exact). Sensing, metrics and the planners keep
  the truth.
* **Frames** (cost): everything the air and the estimator add is renewed once a frame
  (FRAME physics steps, 50 Hz: the wind at each drone, the estimate's errors, each rotor's
  downwash and ground-effect thrust factor) in one compiled pass over all drones and held
  between, so a physics step pays a handful of additions per drone for it. The still-air
  kernel (`urbansim.actuation._rotor_step`) is another compiled function, untouched by
  any of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from urbansim.config import Config, param, require

KNOT = 0.514444   # m/s
FOOT = 0.3048     # m
TURBULENCE_LEVELS = ("none", "light", "moderate", "severe")
#: MIL-F-8785C low-altitude intensities: the wind speed at 20 ft, m/s
W20 = {"light": 15.0 * KNOT, "moderate": 30.0 * KNOT, "severe": 45.0 * KNOT}
DRYDEN_MIN_HEIGHT = 10.0 * FOOT   # m, MIL-HDBK-1797: the low-altitude form is held below 10 ft
DRYDEN_MIN_SPEED = 2.0            # m/s, the slowest the frozen field is convected past a drone
GROUND_EFFECT_MIN_HEIGHT = 0.5    # rotor radii: the Cheeseman-Bennett law is held below this height
DOWNWASH_HALF_ANGLE_DEG = math.degrees(math.atan(0.188))  # round jet: twice its half-velocity width
JET_B = 5.8                       # round-jet centreline decay constant (Pope 2000)
BLOCK = 250                       # physics steps of noise drawn at a time
FRAME = 5                         # physics steps per update of the turbulence and the pose estimate (50 Hz)


@dataclass(frozen=True)
class EstimationNoise(Config):
    """What the estimate's errors are: per axis, 1 sigma; white noise per physics step plus a
    bias that random-walks. Defaults: an RTK GNSS fix (u-blox ZED-F9P: 0.01 m + 1 ppm
    CEP horizontal, 0.05 m/s velocity) fused with a MEMS IMU (Bosch BMI088 gyro:
    0.014 deg/s/sqrt(Hz); AHRS attitude ~0.2 deg), as a typical survey drone flies."""

    position: float = param(0.02, "m", low=0.0, high=10.0, doc="position white noise")
    position_walk: float = param(0.002, "m/sqrt(s)", low=0.0, high=1.0, doc="position bias random walk")
    velocity: float = param(0.05, "m/s", low=0.0, high=10.0, doc="velocity white noise")
    velocity_walk: float = param(0.002, "m/s/sqrt(s)", low=0.0, high=1.0, doc="velocity bias random walk")
    attitude_deg: float = param(0.2, "deg", low=0.0, high=10.0, doc="attitude white noise, each axis")
    attitude_walk_deg: float = param(0.01, "deg/sqrt(s)", low=0.0, high=1.0,
                                     doc="attitude bias random walk, each axis")
    rate_deg: float = param(0.16, "deg/s", low=0.0, high=10.0,
                            doc="body-rate white noise (0.014 deg/s/sqrt(Hz) over 125 Hz)")
    rate_walk_deg: float = param(0.003, "deg/s/sqrt(s)", low=0.0, high=1.0, doc="gyro bias random walk")


@dataclass(frozen=True)
class DisturbanceSpec(Config):
    """What disturbs the flight; everything off by default (the paper's presets fly in still
    air on a perfect state). See the module docstring for the models."""

    wind_speed: float = param(0.0, "m/s", low=0.0, high=20.0, doc="mean wind speed")
    wind_direction_deg: float = param(0.0, "deg", low=-360.0, high=360.0,
                                      doc="direction the mean wind blows toward, counter-clockwise from +x (east)")
    turbulence: str = param("none", choices=TURBULENCE_LEVELS,
                            doc="Dryden turbulence intensity (MIL-F-8785C low altitude)")
    turbulence_height: float | None = param(None, "m", low=0.1, high=300.0, optional=True, kind="float",
                                            doc="height the turbulence level is evaluated at; none: the sensing altitude")
    gusts: bool = param(False, doc="discrete 1-cosine gusts, Poisson arrivals")
    gust_speed: float = param(4.0, "m/s", low=0.0, high=20.0, doc="peak speed of a discrete gust")
    gust_duration: float = param(2.0, "s", low=0.05, high=60.0, doc="length of a discrete gust")
    gust_interval: float = param(30.0, "s", low=0.1, high=1e5, doc="mean time between discrete gusts")
    estimation_noise: bool = param(False, doc="the controller flies on a noisy state estimate")
    noise: EstimationNoise = param(default_factory=EstimationNoise, kind="any",
                                   doc="the estimate's error figures")
    downwash: bool = param(False, doc="thrust lost in the wake of a drone above")
    ground_effect: bool = param(False, doc="thrust gained near the ground (Cheeseman-Bennett)")

    def check(self) -> None:
        require(isinstance(self.noise, EstimationNoise), "noise", "must be an EstimationNoise")
        self.noise.validate()

    @property
    def windy(self) -> bool:
        return self.wind_speed > 0.0 or self.turbulence != "none" or self.gusts

    @property
    def active(self) -> bool:
        """Anything on: the rotor kernel then runs its air and estimator paths."""
        return self.windy or self.estimation_noise or self.downwash or self.ground_effect


# -- the models as plain functions (the documented curves) ------------------------------------

def dryden_parameters(level: str, height: float) -> tuple[float, float, float, float, float, float]:
    """(sigma_u, sigma_v, sigma_w) m/s and (L_u, L_v, L_w) m of MIL-F-8785C's low-altitude
    Dryden model at `height` m for intensity `level`; zeros for 'none'."""
    if level == "none":
        return (0.0, 0.0, 0.0, 1.0, 1.0, 1.0)
    h = max(height, DRYDEN_MIN_HEIGHT) / FOOT
    sigma_w = 0.1 * W20[level]
    base = 0.177 + 0.000823 * h
    sigma_uv = sigma_w / base ** 0.4
    length_uv = h / base ** 1.2 * FOOT
    return (sigma_uv, sigma_uv, sigma_w, length_uv, length_uv, h * FOOT)


def dryden_autocorrelation(axis: str, lag: np.ndarray, sigma: float, length: float, speed: float) -> np.ndarray:
    """The Dryden spectra's autocorrelation at time lags (s): u sigma^2 exp(-V t / L); v and
    w sigma^2 (1 - V t / (2 L)) exp(-V t / L)."""
    xi = speed * np.abs(np.asarray(lag, dtype=float)) / length
    if axis == "u":
        return sigma ** 2 * np.exp(-xi)
    return sigma ** 2 * (1.0 - 0.5 * xi) * np.exp(-xi)


def dryden_filter(axis: str, sigma: float, length: float, speed: float, dt: float) -> tuple[float, float, float, float]:
    """(a, b, c1, c2) of the per-step filter x1 <- a x1 + b n, x2 <- a x2 + (1 - a) x1,
    y = c1 x1 + c2 x2 (n standard normal), a discretisation of the Dryden form of `axis`
    whose stationary output variance is exactly sigma^2."""
    a = math.exp(-speed * dt / length)
    if sigma == 0.0:
        return a, 0.0, 1.0, 0.0
    if axis == "u":
        return a, sigma * math.sqrt(1.0 - a * a), 1.0, 0.0
    c1, c2 = math.sqrt(3.0), 1.0 - math.sqrt(3.0)
    # stationary covariance of (x1, x2) for b = 1: P = A P A^T + B B^T, A = [[a, 0], [1 - a, a]]
    p11 = 1.0 / (1.0 - a * a)
    p12 = a * (1.0 - a) * p11 / (1.0 - a * a)
    p22 = ((1.0 - a) ** 2 * p11 + 2.0 * a * (1.0 - a) * p12) / (1.0 - a * a)
    var = c1 * c1 * p11 + 2.0 * c1 * c2 * p12 + c2 * c2 * p22
    return a, sigma / math.sqrt(var), c1, c2


def ground_effect_ratio(height: np.ndarray | float, rotor_radius: float) -> np.ndarray:
    """T_IGE / T_OGE of a rotor `height` m above the ground (Cheeseman-Bennett), held below
    GROUND_EFFECT_MIN_HEIGHT rotor radii."""
    z = np.maximum(np.asarray(height, dtype=float), GROUND_EFFECT_MIN_HEIGHT * rotor_radius)
    return 1.0 / (1.0 - (rotor_radius / (4.0 * z)) ** 2)


def climb_thrust_ratio(x: np.ndarray | float) -> np.ndarray:
    """T / T_c of a rotor keeping its still-air power in an axial inflow x = w / v_h
    (momentum theory): 1 / u, u the real root of u^3 - x u^2 = 1."""
    x = np.maximum(np.asarray(x, dtype=float), 0.0)
    u = 1.0 + x
    for _ in range(30):
        u = u - (u ** 3 - x * u * u - 1.0) / (3.0 * u * u - 2.0 * x * u)
    return 1.0 / u


def induced_velocity(thrust: float, rotor_area: float, air_density: float) -> float:
    """Hover induced velocity sqrt(T / (2 rho A)), m/s (momentum theory)."""
    return math.sqrt(max(thrust, 0.0) / (2.0 * air_density * rotor_area))


def downwash_inflow(dz: float, r: float, upper_thrust: float, rotor_area: float, air_density: float,
                    apex_radius: float) -> float:
    """Axial inflow (m/s, downward) the wake of a drone with total thrust `upper_thrust` N
    gives `dz` m below it and `r` m off its axis: 0 outside the cone."""
    if dz <= 0.0 or r > apex_radius + dz * math.tan(math.radians(DOWNWASH_HALF_ANGLE_DEG)):
        return 0.0
    jet = 2.0 * induced_velocity(upper_thrust, rotor_area, air_density)
    return jet * min(1.0, JET_B * slipstream_diameter(rotor_area) / dz)


def slipstream_diameter(rotor_area: float) -> float:
    """m, the contracted far-wake diameter of a disc of `rotor_area` m^2 (momentum theory)."""
    return 2.0 * math.sqrt(rotor_area / math.pi) / math.sqrt(2.0)


# -- the state the rotor kernel advances --------------------------------------------------------

# header of the air buffer (float64 words); the kernel reads these by index
H_CURSOR = 0        # physics step within the current noise block
H_WIND = 1          # 1.0: mean wind, turbulence or gusts on
H_ESTIMATE = 2      # 1.0: write the estimate
H_DOWNWASH = 3
H_GROUND = 4
H_MEAN = 5          # mean wind x y z
H_AXIS = 8          # turbulence u axis x y (v is its left normal)
H_FILTER = 10       # (a, b, c1, c2) for u, v, w
H_ROTOR_R = 22      # rotor radius, m
H_ROTOR_Z = 23      # rotor height above the body origin, m
H_AREA = 24         # the four rotors' area, m^2
H_RHO = 25
H_CONE_TAN = 26
H_APEX = 27
H_CORE = 28         # B D: length of the jet's constant-speed core, m
H_SIGMA = 29        # white noise sigmas: position, velocity, attitude (rad), rate (rad/s)
H_WALK_DT = 33      # 1 / FRAMES: share of a block's bias increment per frame
H_TURBULENT = 34    # 1.0: Dryden turbulence on
H_PERS = 35         # offsets of the persistent columns, the turbulence noise, the estimate
H_TURB_NOISE = 36   # noise and the bias increments
H_EST_NOISE = 37
H_WALK = 38
H_ROTOR_XY = 40     # each rotor's body (x, y), m
HEADER = 48

# per-drone persistent columns
P_TURB = 0          # Dryden filter states: x1 u v w, x2 u v w
P_BIAS = 6          # position 3, velocity 3, attitude 3, rate 3
P_WIND = 18         # the wind at the drone this frame (x y z), m/s
P_DOWNWASH = 21     # the thrust factor downwash gives this frame
P_FACTOR = 22       # each rotor's thrust factor this frame (downwash x ground effect)
P_ERROR = 26        # the estimate's errors this frame: position 3, velocity 3, rate 3
P_TURN = 35         # the estimate's attitude error this frame, a unit quaternion (w x y z)
P_COLS = 39
FRAMES = BLOCK // FRAME
EST_COLS = 12       # per drone per frame: position 3, velocity 3, attitude 3, rate 3
WALK_COLS = 12      # per drone per block: bias increments


class AirModel:
    """Per-drone air and estimator state for the rotor kernel, built from a `DisturbanceSpec`.

    `buffer` is the flat float64 array the kernel takes; `estimate_qpos` (n, 7) and
    `estimate_qvel` (n, 6) are views of it holding what the controller should read when
    `estimating`, and `wind` (n, 3) the wind at each drone this frame.
    """

    def __init__(self, spec: DisturbanceSpec, n_agents: int, timestep: float, height: float,
                 rotor_radius: float, rotor_height: float, rotor_area: float, apex_radius: float,
                 air_density: float, seed: int,
                 rotor_positions: tuple[tuple[float, float], ...] = ((0.0, 0.0),) * 4) -> None:
        spec.validate()
        self.spec = spec
        self.n = n_agents
        self.timestep = timestep
        self.seed = seed
        n = n_agents
        sizes = [HEADER, 3 * FRAMES, n * P_COLS, n * 7, n * 6, FRAMES * n * 3, FRAMES * n * EST_COLS,
                 n * WALK_COLS]
        offsets = np.cumsum([0, *sizes])
        self.buffer = np.zeros(int(offsets[-1]))
        b = self.buffer
        self.gust = b[offsets[1]:offsets[2]].reshape(FRAMES, 3)
        self.persistent = b[offsets[2]:offsets[3]].reshape(n, P_COLS)
        self.estimate_qpos = b[offsets[3]:offsets[4]].reshape(n, 7)
        self.estimate_qvel = b[offsets[4]:offsets[5]].reshape(n, 6)
        self.turbulence_noise = b[offsets[5]:offsets[6]].reshape(FRAMES, n, 3)
        self.estimate_noise = b[offsets[6]:offsets[7]].reshape(FRAMES, n, EST_COLS)
        self.walk = b[offsets[7]:offsets[8]].reshape(n, WALK_COLS)
        self.wind = self.persistent[:, P_WIND:P_WIND + 3]
        self.downwash_factor = self.persistent[:, P_DOWNWASH]
        b[H_PERS], b[H_TURB_NOISE], b[H_EST_NOISE], b[H_WALK] = offsets[2], offsets[5], offsets[6], offsets[7]

        b[H_WIND] = 1.0 if spec.windy else 0.0
        b[H_TURBULENT] = 1.0 if spec.turbulence != "none" else 0.0
        b[H_ESTIMATE] = 1.0 if spec.estimation_noise else 0.0
        b[H_DOWNWASH] = 1.0 if spec.downwash else 0.0
        b[H_GROUND] = 1.0 if spec.ground_effect else 0.0
        heading = math.radians(spec.wind_direction_deg)
        self.heading = heading
        b[H_MEAN:H_MEAN + 3] = (spec.wind_speed * math.cos(heading), spec.wind_speed * math.sin(heading), 0.0)
        b[H_AXIS:H_AXIS + 2] = (math.cos(heading), math.sin(heading))
        h = spec.turbulence_height if spec.turbulence_height is not None else height
        su, sv, sw, lu, lv, lw = dryden_parameters(spec.turbulence, h)
        self.dryden = (su, sv, sw, lu, lv, lw)
        self.convection = max(spec.wind_speed, DRYDEN_MIN_SPEED)
        for k, (axis, s, length) in enumerate((("u", su, lu), ("v", sv, lv), ("w", sw, lw))):
            # advanced once a frame: the shortest filter time constant (L_w / V, 0.2 s at 15 m/s
            # and 4 m) is ten frames or more
            b[H_FILTER + 4 * k:H_FILTER + 4 * k + 4] = dryden_filter(axis, s, length, self.convection,
                                                                     FRAME * timestep)
        b[H_ROTOR_R], b[H_ROTOR_Z], b[H_AREA], b[H_RHO] = rotor_radius, rotor_height, rotor_area, air_density
        b[H_ROTOR_XY:H_ROTOR_XY + 8] = np.asarray(rotor_positions, dtype=float).ravel()
        b[H_CONE_TAN] = math.tan(math.radians(DOWNWASH_HALF_ANGLE_DEG))
        b[H_APEX] = apex_radius
        b[H_CORE] = JET_B * slipstream_diameter(rotor_area)
        noise = spec.noise
        on = 1.0 if spec.estimation_noise else 0.0
        b[H_SIGMA:H_SIGMA + 4] = (on * noise.position, on * noise.velocity, on * math.radians(noise.attitude_deg),
                                  on * math.radians(noise.rate_deg))
        self._walk_sigma = on * math.sqrt(BLOCK * timestep) * np.repeat(
            [noise.position_walk, noise.velocity_walk, math.radians(noise.attitude_walk_deg),
             math.radians(noise.rate_walk_deg)], 3)
        b[H_WALK_DT] = 1.0 / FRAMES
        # the end of each frame's first step, from the block's start: when a frame's gust is taken
        self._frame_end = (np.arange(FRAMES) * FRAME + 1) * timestep
        self._scheduled: list[tuple[float, float]] = []
        self.reset()

    @property
    def estimating(self) -> bool:
        return self.spec.estimation_noise

    def reset(self, qpos: np.ndarray | None = None, qvel: np.ndarray | None = None) -> None:
        """Back to the start: calm filters, zero biases, the estimate at the truth, the
        generator re-seeded (a reset mission flies the same air again)."""
        self.rng = np.random.default_rng(np.random.SeedSequence([self.seed, 0xA1B]))
        # the estimator's errors have a stream of their own: switching estimation noise on
        # leaves the wind the drones meet unchanged, and SFC64 draws a normal in two thirds
        # of PCG64's time (9.5 against 14.2 ns measured), most of this model's draws
        self.estimate_rng = np.random.Generator(np.random.SFC64(np.random.SeedSequence([self.seed, 0xE57])))
        self.persistent[:] = 0.0
        self.persistent[:, P_DOWNWASH] = 1.0
        self.persistent[:, P_FACTOR:P_FACTOR + 4] = 1.0
        self.persistent[:, P_TURN] = 1.0
        self.time = 0.0  # s, start of the next block
        self._next_gust = self._draw_interval() if self.spec.gusts else math.inf
        self._gusts: list[tuple[float, float]] = list(self._scheduled)  # (start, heading)
        if self.spec.turbulence != "none":
            # start each filter in its stationary distribution, not at rest
            self._warm_start()
        if qpos is not None and qvel is not None:
            self.estimate_qpos[:] = qpos
            self.estimate_qvel[:] = qvel
        self.refill()

    def schedule_gust(self, start: float, heading: float | None = None) -> None:
        """Add one discrete gust at time `start` s after reset, toward `heading` rad (default:
        the mean wind's direction); kept over resets."""
        self._scheduled.append((start, self.heading if heading is None else heading))
        self._gusts.append(self._scheduled[-1])
        self.buffer[H_WIND] = 1.0

    def _draw_interval(self) -> float:
        return float(self.rng.exponential(self.spec.gust_interval))

    def _warm_start(self) -> None:
        a = self.buffer[H_FILTER:H_FILTER + 12].reshape(3, 4)
        for k in range(3):
            ak, bk, c1, c2 = a[k]
            if bk == 0.0:
                continue
            # stationary covariance of (x1, x2) of the filter (see dryden_filter)
            p11 = bk * bk / (1.0 - ak * ak)
            p12 = ak * (1.0 - ak) * p11 / (1.0 - ak * ak)
            p22 = ((1.0 - ak) ** 2 * p11 + 2.0 * ak * (1.0 - ak) * p12) / (1.0 - ak * ak)
            chol = np.linalg.cholesky(np.array([[p11, p12], [p12, p22]]))
            z = self.rng.standard_normal((self.n, 2)) @ chol.T
            self.persistent[:, P_TURB + k] = z[:, 0]
            self.persistent[:, P_TURB + 3 + k] = z[:, 1]

    def refill(self) -> None:
        """Draw the next block of noise and gusts in place; the kernel reads it from step 0.
        Only what is on is drawn: still parts cost no random numbers."""
        self.buffer[H_CURSOR] = 0.0
        if self.spec.turbulence != "none":
            self.rng.standard_normal(out=self.turbulence_noise)
        if self.spec.estimation_noise:
            self.estimate_rng.standard_normal(out=self.estimate_noise)
            self.estimate_rng.standard_normal(out=self.walk)
            self.walk *= self._walk_sigma
        if self._gusts or self.spec.gusts:
            self.gust[:] = 0.0
            self._fill_gusts()
        self.time += BLOCK * self.timestep

    def _fill_gusts(self) -> None:
        t = self.time + self._frame_end  # when each frame's gust is taken
        end = self.time + BLOCK * self.timestep
        while self.spec.gusts and self._next_gust <= end:
            heading = self.heading if self.spec.wind_speed > 0 else float(self.rng.uniform(-math.pi, math.pi))
            self._gusts.append((self._next_gust, heading))
            self._next_gust += self._draw_interval()
        d = self.spec.gust_duration
        keep = []
        for start, heading in self._gusts:
            s = t - start
            inside = (s >= 0) & (s <= d)
            if inside.any():
                shape = 0.5 * self.spec.gust_speed * (1.0 - np.cos(2.0 * math.pi * s[inside] / d))
                self.gust[inside, 0] += shape * math.cos(heading)
                self.gust[inside, 1] += shape * math.sin(heading)
            if start + d > t[0]:
                keep.append((start, heading))
        self._gusts = keep


def gust_profile(t: np.ndarray, start: float, speed: float, duration: float) -> np.ndarray:
    """Speed (m/s) of a 1-cosine gust of peak `speed` over `duration` s starting at `start`."""
    s = np.asarray(t, dtype=float) - start
    return np.where((s >= 0) & (s <= duration), 0.5 * speed * (1.0 - np.cos(2.0 * math.pi * s / duration)), 0.0)
