"""The assembled world: a city, n quadrotors and the MuJoCo model that joins them.

`build_world(city, WorldConfig(...))` is the one function from data to simulation. It
builds the model through `mujoco.MjSpec` (the vehicle attached n times with a prefix),
looks every MuJoCo id and address up once, and exposes per-drone state as (n, ...) views
into mjData, so the step path never searches by name.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
import shapely

from urbansim.actuation import AIR_DENSITY, RotorBank
from urbansim.atomic import write_atomic
from urbansim.city import City
from urbansim.config import Config, param
from urbansim.disturbance import AirModel
from urbansim.errors import ConfigError
from urbansim.spec import MissionSpec
from urbansim.vehicle import GRAVITY, VEHICLE_BODY, VehicleParams

GROUP_GROUND = 0
GROUP_BUILDING = 3
BUILDING_GEOMGROUP = np.array([0, 0, 0, 1, 0, 0], dtype=np.uint8)  # for mj_ray / mj_multiRay
MAX_AGENTS = 1000  # drones in one world; more would take minutes to compile



@dataclass(frozen=True)
class WorldConfig(Config):
    """How to assemble a world around a mission spec: the team, its start and the physics."""

    n_agents: int = param(10, low=1, high=MAX_AGENTS, doc="drones in the world")
    seed: int = param(0, low=0, doc="trial seed of the start poses")
    start_clearance: float = param(1.0, "m", low=0.0, high=50.0,
                                   doc="free gap between a start pose and any building")
    start_separation: float = param(3.0, "m", low=1.5, high=100.0,
                                    doc="minimum distance between two start positions (the drone is 1 m wide)")
    drag: bool = param(True, doc="quadratic air drag on the drones' hulls")
    contacts: bool = param(True, doc="collisions between drones, buildings and ground")
    ceiling_margin: float = param(50.0, "m", low=1.0, high=1000.0,
                                  doc="height above the tallest roof (or the start) that still counts as inside")
    building_tile: float = param(1000.0, "m", low=1.0, high=1000.0,
                                 doc="buildings in one map tile of this size share a static body")


@dataclass
class World:
    """A compiled model with cached ids and per-drone views into its state."""

    spec: MissionSpec
    config: WorldConfig
    vehicle: VehicleParams
    model: mujoco.MjModel
    data: mujoco.MjData
    start_positions: np.ndarray          # (n, 3) m
    drone_body_ids: np.ndarray           # (n,)
    drone_geom_ids: np.ndarray           # (n,) collision hulls
    camera_site_ids: np.ndarray          # (n,)
    building_geom_ids: np.ndarray        # (n_buildings,) in city order
    ground_geom_id: int
    qpos: np.ndarray = field(repr=False)  # (n, 7) view: position (m), quaternion (w, x, y, z)
    qvel: np.ndarray = field(repr=False)  # (n, 6) view: linear velocity world (m/s), body rates (rad/s)
    xfrc: np.ndarray = field(repr=False)  # (n, 6) view: applied world force (N), torque (N m)
    rotors: RotorBank = field(repr=False)
    mjspec: mujoco.MjSpec | None = field(default=None, repr=False)

    @property
    def city(self) -> City:
        return self.spec.city

    @property
    def n_agents(self) -> int:
        return self.config.n_agents

    @property
    def timestep(self) -> float:
        return float(self.model.opt.timestep)

    @property
    def positions(self) -> np.ndarray:
        """(n, 3) view of body positions, m."""
        return self.qpos[:, :3]

    @property
    def quaternions(self) -> np.ndarray:
        """(n, 4) view of body orientations (w, x, y, z)."""
        return self.qpos[:, 3:7]

    @property
    def velocities(self) -> np.ndarray:
        """(n, 3) view of linear velocities in the world frame, m/s."""
        return self.qvel[:, :3]

    @property
    def body_rates(self) -> np.ndarray:
        """(n, 3) view of angular velocities in the body frame, rad/s."""
        return self.qvel[:, 3:6]

    @property
    def control_qpos(self) -> np.ndarray:
        """(n, 7) what the controller reads: the state estimate when estimation noise is on,
        else the true `qpos` itself."""
        air = self.rotors.air
        return air.estimate_qpos if air is not None and air.estimating else self.qpos

    @property
    def control_qvel(self) -> np.ndarray:
        """(n, 6) the controller's view of `qvel` (see `control_qpos`)."""
        air = self.rotors.air
        return air.estimate_qvel if air is not None and air.estimating else self.qvel

    @property
    def wind(self) -> np.ndarray:
        """(n, 3) m/s, the wind at each drone at the last physics step (zeros in still air)."""
        air = self.rotors.air
        return air.wind if air is not None else np.zeros((self.n_agents, 3))

    @property
    def ceiling(self) -> float:
        """m, the top of the world box."""
        return world_box(self.spec, self.config)[5]

    def reset(self) -> None:
        """Back to the start poses, level, at rest, rotors at hover thrust."""
        mujoco.mj_resetData(self.model, self.data)
        # undo what parking a diverged drone changed in the model
        contact = 1 if self.config.contacts else 0
        self.model.geom_contype[self.drone_geom_ids] = contact
        self.model.geom_conaffinity[self.drone_geom_ids] = contact
        self.model.body_gravcomp[self.drone_body_ids] = 0.0
        self.qpos[:, :3] = self.start_positions
        self.qpos[:, 3:7] = (1.0, 0.0, 0.0, 0.0)
        self.qvel[:] = 0.0
        self.rotors.reset(self.vehicle.hover_rotor_thrust)
        mujoco.mj_forward(self.model, self.data)

    def save_xml(self, path: str | Path) -> None:
        """Write the model as plain MJCF that `mujoco.MjModel.from_xml_path` loads alone."""
        assert self.mjspec is not None, "world was built without keeping its MjSpec"
        write_atomic(path, self.mjspec.to_xml())


def sample_start_positions(spec: MissionSpec, config: WorldConfig, rng: np.random.Generator) -> np.ndarray:
    """Uniform start positions in free space at the sensing altitude, clear of buildings and
    of each other.

    Clear means: the drone's whole body plus `start_clearance` stays off every footprint
    and the map edge, and no two starts are closer than `start_separation`.
    """
    city = spec.city
    n = config.n_agents
    margin = spec.half_diagonal + config.start_clearance
    region = city.free_space.buffer(-margin)
    if city.courtyards:
        # an enclosed courtyard is no place to start: a drone there must climb out first
        region = region.difference(shapely.union_all(city.courtyards).buffer(margin))
    region = region.intersection(shapely.box(margin, margin, city.extent[0] - margin, city.extent[1] - margin))
    if region.is_empty:
        raise ConfigError("agents", "the city leaves no free ground wide enough to place a drone")
    # the densest packing of discs of diameter s covers ~0.9069 of the area
    capacity = int(region.area / (math.sqrt(3) / 2 * config.start_separation ** 2))
    if n > capacity:
        raise ConfigError("agents", f"{n} drones do not fit: this city's free space places at most "
                                    f"about {capacity} at {config.start_separation} m apart")
    x0, y0, x1, y1 = region.bounds
    shapely.prepare(region)
    chosen: list[np.ndarray] = []
    min_d2 = config.start_separation ** 2
    attempts = 0
    while len(chosen) < n:
        attempts += 1
        if attempts > 2000:
            raise ConfigError("agents", f"could place only {len(chosen)} of {n} drones "
                                        f"{config.start_separation} m apart in this city's free space")
        batch = rng.uniform((x0, y0), (x1, y1), size=(4 * n, 2))
        batch = batch[shapely.contains_xy(region, batch[:, 0], batch[:, 1])]
        for p in batch:
            if chosen and np.min(np.sum((np.asarray(chosen) - p) ** 2, axis=1)) < min_d2:
                continue
            chosen.append(p)
            if len(chosen) == n:
                break
    xy = np.asarray(chosen)
    return np.column_stack([xy, np.full(n, spec.altitude)])


WORLD_MARGIN = 5.0  # m past the map edge that still counts as inside the world


def world_box(spec: MissionSpec, config: WorldConfig) -> tuple[float, float, float, float, float, float]:
    """(x0, x1, y0, y1, z0, z1) m: a drone beyond it has left the world."""
    city = spec.city
    l1, l2 = city.extent
    ceiling = max(city.tallest + spec.clearance, spec.altitude) + config.ceiling_margin
    return (-WORLD_MARGIN, l1 + WORLD_MARGIN, -WORLD_MARGIN, l2 + WORLD_MARGIN, -1.0, ceiling)


def park_positions(spec: MissionSpec, n: int) -> np.ndarray:
    """Where diverged drones are put: in a row far above the map, 3 m apart, out of the way."""
    altitude = spec.city.tallest + spec.clearance + 200.0
    return np.column_stack([3.0 * np.arange(n), np.full(n, -10.0), np.full(n, altitude)])


def _camera_framing_height(extent: tuple[float, float], fovy_deg: float, aspect: float) -> float:
    half_v = math.radians(fovy_deg) / 2
    needed = max(extent[1], extent[0] / aspect) / 2 * 1.08
    return needed / math.tan(half_v)


def build_mjspec(mission: MissionSpec, config: WorldConfig, start_positions: np.ndarray) -> mujoco.MjSpec:
    """The whole scene as an MjSpec: ground, buildings, lights, cameras, n drones."""
    city = mission.city
    l1, l2 = city.extent
    spec = mujoco.MjSpec()
    spec.modelname = f"urbansim_{city.name}"
    spec.option.timestep = mission.timestep
    spec.option.gravity = (0.0, 0.0, -GRAVITY)
    # drag is applied with the rotor wrench (urbansim.actuation); MuJoCo's fluid pass stays off
    spec.option.density = 0.0
    spec.visual.global_.offwidth = 1920
    spec.visual.global_.offheight = 1080
    spec.visual.map.zfar = 200.0
    spec.stat.extent = float(max(l1, l2))
    spec.stat.center = (l1 / 2, l2 / 2, 0.0)

    ground_tex = spec.add_texture(name="ground", type=mujoco.mjtTexture.mjTEXTURE_2D,
                                  builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
                                  rgb1=(0.42, 0.45, 0.40), rgb2=(0.38, 0.41, 0.36), width=512, height=512)
    ground_mat = spec.add_material(name="ground", texrepeat=(l1 / 4, l2 / 4))
    ground_mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = ground_tex.name
    spec.add_material(name="building", rgba=(0.72, 0.70, 0.66, 1.0))

    world = spec.worldbody
    world.add_light(name="sun", type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, pos=(l1 / 2, l2 / 2, 100),
                    dir=(0.3, 0.2, -1.0), diffuse=(0.8, 0.8, 0.8), castshadow=True)
    world.add_light(name="fill", type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, pos=(l1 / 2, l2 / 2, 100),
                    dir=(-0.3, -0.2, -1.0), diffuse=(0.3, 0.3, 0.3), castshadow=False)
    # a plane is infinite for collisions; its size only sets how it is drawn
    world.add_geom(name="ground", type=mujoco.mjtGeom.mjGEOM_PLANE, size=(l1 / 2, l2 / 2, 1.0),
                   pos=(l1 / 2, l2 / 2, 0.0), material="ground", group=GROUP_GROUND)
    contype = 1 if config.contacts else 0
    # buildings are grouped into static bodies by map tile, a kilometre square by default:
    # MuJoCo computes every body at every step, contacts or not (44 bodies of 12 m tiles
    # cost a quarter of a contact-free step on `mixed`), while its midphase already finds,
    # inside a body, the buildings near a drone; the contact gate (urbansim.clearance) also
    # switches a tile's body out of the collision pass when no drone can reach it
    tiles: dict[tuple[int, int], mujoco.MjsBody] = {}
    for i, b in enumerate(city.buildings):
        cx, cy = b.polygon.centroid.coords[0]
        key = (int(cx // config.building_tile), int(cy // config.building_tile))
        if key not in tiles:
            tiles[key] = world.add_body(name=f"block{key[0]}_{key[1]}")
        building = tiles[key]
        if b.is_axis_aligned_box:
            x0, y0, x1, y1 = b.bounds
            building.add_geom(name=f"building{i}", type=mujoco.mjtGeom.mjGEOM_BOX,
                           size=((x1 - x0) / 2, (y1 - y0) / 2, b.height / 2),
                           pos=((x0 + x1) / 2, (y0 + y1) / 2, b.height / 2),
                           material="building", group=GROUP_BUILDING, contype=contype, conaffinity=contype,
                           density=0.0)
        else:
            vertices = [(x, y, z) for x, y in b.footprint for z in (0.0, b.height)]
            spec.add_mesh(name=f"building{i}", uservert=np.asarray(vertices).ravel().tolist())
            building.add_geom(name=f"building{i}", type=mujoco.mjtGeom.mjGEOM_MESH, meshname=f"building{i}",
                           material="building", group=GROUP_BUILDING, contype=contype, conaffinity=contype,
                           density=0.0)
    aspect = 16 / 9
    fovy = 45.0
    height = _camera_framing_height(city.extent, fovy, aspect) + city.tallest
    world.add_camera(name="top", pos=(l1 / 2, l2 / 2, height), quat=(1, 0, 0, 0), fovy=fovy)
    world.add_camera(name="overview", pos=(l1 / 2, -0.6 * l2, 0.9 * max(l1, l2)),
                     xyaxes=(1, 0, 0, 0, 0.8, 0.6), fovy=fovy)

    vehicle_text = Path(mission.vehicle_xml).read_text()
    for i, p in enumerate(start_positions):
        vehicle = mujoco.MjSpec.from_string(vehicle_text)
        # the rotor constants live in VehicleParams; n copies of them would only slow attach
        for numeric in list(vehicle.numerics):
            vehicle.delete(numeric)
        frame = world.add_frame(pos=tuple(float(v) for v in p))
        body = frame.attach_body(vehicle.body(VEHICLE_BODY), f"drone{i}/", "")
        if not config.contacts:
            for geom in body.geoms:
                geom.contype = 0
                geom.conaffinity = 0
    # MuJoCo's broadphase takes an array of every body pair (4 bytes each) from the arena,
    # whose default size runs out near 3000 bodies: a large imported city needs more
    bodies = 1 + len(tiles) + len(start_positions)
    pair_bytes = 4 * bodies * (bodies - 1) // 2
    if pair_bytes > 4 * 2 ** 20:
        spec.memory = pair_bytes + 32 * 2 ** 20
    return spec


def air_model(spec: MissionSpec, config: WorldConfig) -> AirModel | None:
    """The mission's air and estimator, from its one `DisturbanceSpec`; None when all is off.

    Seeded from the trial seed, apart from the start poses' stream."""
    d = spec.disturbance
    if not d.active:
        return None
    v = spec.vehicle
    return AirModel(d, config.n_agents, spec.timestep, spec.altitude, rotor_radius=v.rotor_radius,
                    rotor_height=v.rotor_height, rotor_area=v.rotor_area, apex_radius=v.rotor_span,
                    air_density=AIR_DENSITY, seed=config.seed,
                    rotor_positions=tuple(map(tuple, v.rotor_positions)))


def build_world(spec: MissionSpec, config: WorldConfig = WorldConfig(), keep_spec: bool = True) -> World:
    """Compile `spec.city` with `config.n_agents` drones; start poses drawn from `config.seed`."""
    config.validate()
    city = spec.city
    vehicle = spec.vehicle
    rng = np.random.default_rng(np.random.SeedSequence([config.seed, 0x57A27]))
    starts = sample_start_positions(spec, config, rng)
    mjspec = build_mjspec(spec, config, starts)
    model = mjspec.compile()
    data = mujoco.MjData(model)
    n = config.n_agents

    def ids(kind: mujoco.mjtObj, names: list[str]) -> np.ndarray:
        out = np.array([mujoco.mj_name2id(model, kind, name) for name in names], dtype=np.int64)
        assert (out >= 0).all(), f"missing {kind} in built model"
        return out

    body_ids = ids(mujoco.mjtObj.mjOBJ_BODY, [f"drone{i}/{VEHICLE_BODY}" for i in range(n)])
    joint_ids = ids(mujoco.mjtObj.mjOBJ_JOINT, [f"drone{i}/root" for i in range(n)])
    qpos_adr = model.jnt_qposadr[joint_ids]
    qvel_adr = model.jnt_dofadr[joint_ids]
    # the views below need each drone's state laid out back to back, in drone order
    assert np.array_equal(qpos_adr, 7 * np.arange(n) + qpos_adr[0]) and model.nq == 7 * n
    assert np.array_equal(qvel_adr, 6 * np.arange(n) + qvel_adr[0]) and model.nv == 6 * n
    assert np.array_equal(body_ids, np.arange(n) + body_ids[0])
    qpos = data.qpos.reshape(n, 7)
    qvel = data.qvel.reshape(n, 6)
    xfrc = data.xfrc_applied[body_ids[0]:body_ids[0] + n]
    world = World(
        spec=spec, config=config, vehicle=vehicle, model=model, data=data,
        start_positions=starts,
        drone_body_ids=body_ids,
        drone_geom_ids=ids(mujoco.mjtObj.mjOBJ_GEOM, [f"drone{i}/hull" for i in range(n)]),
        camera_site_ids=ids(mujoco.mjtObj.mjOBJ_SITE, [f"drone{i}/camera" for i in range(n)]),
        building_geom_ids=ids(mujoco.mjtObj.mjOBJ_GEOM, [f"building{i}" for i in range(len(city.buildings))]),
        ground_geom_id=int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "ground")),
        qpos=qpos, qvel=qvel, xfrc=xfrc,
        rotors=RotorBank(vehicle, n, spec.timestep, qpos, qvel, xfrc, park_positions(spec, n),
                         world_box=world_box(spec, config), air_density=AIR_DENSITY if config.drag else 0.0,
                         air=air_model(spec, config)),
        mjspec=mjspec if keep_spec else None,
    )
    world.reset()
    return world
