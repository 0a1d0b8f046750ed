"""The quadrotor's parameters, read from its MJCF file so the two cannot disagree."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import mujoco
import numpy as np

from urbansim.errors import ConfigError

ASSETS = Path(__file__).resolve().parent.parent / "assets"
QUADROTOR_XML = ASSETS / "quadrotor.xml"
GRAVITY = 9.81  # m/s^2, the world's gravity (set on every built model)
VEHICLE_BODY = "quadrotor"


@dataclass(frozen=True)
class VehicleParams:
    """Physical constants of one quadrotor, SI units, body frame FLU."""

    mass: float                              # kg
    inertia: tuple[float, float, float]      # kg m^2, principal (Ixx, Iyy, Izz)
    half_size: tuple[float, float, float]    # m, half extents of the collision box
    rotor_positions: tuple[tuple[float, float], ...]  # (x, y) of rotors 0..3 in body frame, m
    rotor_spin: tuple[float, float, float, float]     # +1 counter-clockwise seen from above
    motor_time_constant: float               # s, first-order thrust lag
    thrust_to_weight: float                  # total max thrust / weight
    yaw_moment_per_thrust: float             # m, reaction torque per newton of thrust
    camera_offset: float                     # m, camera site below the body origin (negative z)
    drag_coefficient: float = 1.0            # -, quadratic drag on each hull face
    rotational_damping: float = 0.0          # N m s/rad, linear damping of body rates
    rotor_radius: float = 0.2                # m, each rotor disc (the rotor sites' radius)
    rotor_height: float = 0.0                # m, rotor discs above the body origin along body z

    @property
    def rotor_area(self) -> float:
        """m^2, the four rotor discs together."""
        return 4.0 * np.pi * self.rotor_radius ** 2

    @property
    def rotor_span(self) -> float:
        """m, body centre to the outer edge of a rotor disc, horizontally."""
        return max(float(np.hypot(x, y)) for x, y in self.rotor_positions) + self.rotor_radius

    @property
    def face_areas(self) -> tuple[float, float, float]:
        """Hull face areas seen by air moving along body x, y, z, m^2."""
        hx, hy, hz = (2 * v for v in self.half_size)
        return (hy * hz, hx * hz, hx * hy)

    @property
    def weight(self) -> float:
        return self.mass * GRAVITY

    @property
    def max_rotor_thrust(self) -> float:
        """Per-rotor thrust limit, N."""
        return self.thrust_to_weight * self.weight / 4.0

    @property
    def hover_rotor_thrust(self) -> float:
        return self.weight / 4.0

    def allocation_matrix(self) -> np.ndarray:
        """A (4, 4) map from rotor thrusts to [collective thrust, tau_x, tau_y, tau_z].

        A rotor at (x, y) pushing up by f gives torque (y f, -x f) about body x and y; its
        reaction about z is -spin * k f (a counter-clockwise rotor twists the body clockwise).
        """
        xy = np.asarray(self.rotor_positions)
        spin = np.asarray(self.rotor_spin)
        return np.vstack([np.ones(4), xy[:, 1], -xy[:, 0], -spin * self.yaw_moment_per_thrust])

    @classmethod
    def from_mjcf(cls, path: str | Path = QUADROTOR_XML) -> "VehicleParams":
        return _load(str(path))


@lru_cache(maxsize=8)
def _load(path: str) -> VehicleParams:
    try:
        spec = mujoco.MjSpec.from_file(path)
        model = spec.compile()
    except Exception as exc:  # mujoco raises ValueError with the parser's message
        raise ConfigError(path, f"vehicle MJCF does not load: {exc}") from None

    def numeric(name: str, size: int = 1) -> np.ndarray:
        nid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_NUMERIC, name)
        if nid < 0:
            raise ConfigError(path, f"missing <numeric name={name!r}> in <custom>")
        adr, n = model.numeric_adr[nid], model.numeric_size[nid]
        if n != size:
            raise ConfigError(path, f"<numeric name={name!r}> needs {size} values, has {n}")
        return model.numeric_data[adr:adr + n].copy()

    body = model.body(VEHICLE_BODY)
    hull = model.geom("hull")
    rotors = tuple((float(model.site(f"rotor{i}").pos[0]), float(model.site(f"rotor{i}").pos[1]))
                   for i in range(4))
    params = VehicleParams(
        mass=float(body.mass[0]),
        inertia=tuple(float(v) for v in body.inertia),  # type: ignore[arg-type]
        half_size=tuple(float(v) for v in hull.size),  # type: ignore[arg-type]
        rotor_positions=rotors,
        rotor_spin=tuple(float(v) for v in numeric("rotor_spin", 4)),  # type: ignore[arg-type]
        motor_time_constant=float(numeric("motor_time_constant")[0]),
        thrust_to_weight=float(numeric("thrust_to_weight")[0]),
        yaw_moment_per_thrust=float(numeric("yaw_moment_per_thrust")[0]),
        camera_offset=float(model.site("camera").pos[2]),
        drag_coefficient=float(numeric("drag_coefficient")[0]),
        rotational_damping=float(numeric("rotational_damping")[0]),
        rotor_radius=float(model.site("rotor0").size[0]),
        rotor_height=float(model.site("rotor0").pos[2]),
    )
    if not (params.mass > 0 and params.motor_time_constant > 0 and params.thrust_to_weight > 1):
        raise ConfigError(path, "vehicle needs mass > 0 kg, motor_time_constant > 0 s and thrust_to_weight > 1")
    return params
