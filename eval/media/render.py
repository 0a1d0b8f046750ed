"""Replay a logged run through MuJoCo's renderer: frames, videos, Fig. 1 panels.

`Replay(log, RenderConfig(...))` builds the run's world again (city and drones, from the
log alone), adds an orthographic top-down camera over the whole map, and draws each frame
with MuJoCo's offscreen renderer. Everything shown is in MuJoCo's scene:

* the ground is one texture, rewritten each frame: the ground colour, tinted per drone by
  its region (`voronoi`: the drones' current Voronoi cells of the map; `rectangular`: the
  rectangle the planner assigned), with the sampled points seen so far as light dots;
* each drone's path so far is a chain of line geoms in its colour, red where the log says it
  was not observing (paths are simplified to 0.15 m, breaking at every change of the flag);
* each observing drone's footprint is a flat disc on the ground in its colour;
* the caption (planner, city, n, time, coverage so far) is MuJoCo's own text overlay.

Frame j of a video shows simulated time j * speed / fps, so a run of T seconds gives
floor(T fps / speed) + 1 frames (the first at t = 0, the start poses).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from urbansim.config import Config, param
from urbansim.errors import ConfigError

CAMERAS = ("top", "chase")
QUALITIES = ("fast", "paper")
GROUND_RGB = np.array([0.30, 0.34, 0.30])
ROOF_RGBA = (0.62, 0.60, 0.55, 1.0)
SEEN_RGB = np.array([0.98, 0.92, 0.45])
NOT_OBSERVING_RGB = (1.0, 0.0, 0.0)
REGION_TINT = 0.45
TRAIL_TOLERANCE = 0.15  # m, path simplification
TEXELS_PER_METRE = 4.0
MAX_TEXTURE = 1024


@dataclass(frozen=True)
class RenderConfig(Config):
    """How a logged run is drawn. Sizes in pixels, times in seconds."""

    camera: str = param("top", choices=CAMERAS, doc="top: the whole map from above (orthographic); "
                                                     "chase: following one drone")
    drone: int = param(0, low=0, doc="the drone the chase camera follows")
    width: int = param(1280, "px", low=16, high=7680, doc="frame width (even)")
    height: int = param(720, "px", low=16, high=4320, doc="frame height (even)")
    fps: float = param(30.0, "1/s", low=1.0, high=240.0, doc="video frame rate")
    speed: float = param(10.0, low=0.01, high=10000.0, doc="playback speed: simulated seconds per video second")
    quality: str = param("fast", choices=QUALITIES, doc="fast: no shadows or multisampling; paper: both, "
                                                        "and a higher video bitrate")
    trails: bool = param(True, doc="the paths flown (red where not observing)")
    footprints: bool = param(True, doc="the camera footprint discs")
    regions: bool = param(True, doc="per-drone regions, for voronoi and rectangular")
    points: bool = param(True, doc="the ground points seen so far")
    caption: bool = param(True, doc="planner, city, n, time and coverage so far")

    def check(self) -> None:
        if self.width % 2 or self.height % 2:
            raise ConfigError("width" if self.width % 2 else "height",
                              f"must be even for the H.264 video, got {self.width}x{self.height}")


def frame_count(duration: float, fps: float, speed: float) -> int:
    """Frames in a video of a `duration` s run: one at t = 0, then one every speed / fps s."""
    return int(math.floor(duration * fps / speed + 1e-9)) + 1


class Replay:
    """A logged run, ready to be drawn at any tick (`frame(tick)`), ticks in increasing order being cheapest."""

    def __init__(self, log: Any, config: RenderConfig = RenderConfig()) -> None:
        import mujoco

        from eval.logs.writer import drone_colours
        from eval.media.gl import open_context
        from eval.mission import MissionConfig
        from urbansim.spec import MissionSpec
        from urbansim.world import WorldConfig, build_mjspec

        self.config = config = config.validate()
        self.log = log
        n = log.n_agents
        if config.camera == "chase" and config.drone >= n:
            raise ConfigError("drone", f"the run has drones 0..{n - 1}, got {config.drone}")
        mission = MissionConfig.from_dict(log.config)
        self.mission = mission
        self.spec_ = spec = MissionSpec(city=log.city, tick=mission.tick, timestep=mission.timestep,
                                        sensing=mission.sensing(), clearance=mission.clearance)
        city = log.city
        l1, l2 = city.extent
        self.extent = (l1, l2)
        mj = build_mjspec(spec, WorldConfig(n_agents=n, contacts=False), log.start_positions)
        # one ground texel per 1/TEXELS_PER_METRE m, stretched once over the plane
        self.tex_w = int(min(MAX_TEXTURE, max(16, round(l1 * TEXELS_PER_METRE))))
        self.tex_h = int(min(MAX_TEXTURE, max(16, round(l2 * TEXELS_PER_METRE))))
        tex = mj.texture("ground")
        tex.builtin = mujoco.mjtBuiltin.mjBUILTIN_FLAT
        tex.width, tex.height = self.tex_w, self.tex_h
        tex.rgb1 = tex.rgb2 = tuple(GROUND_RGB)
        mat = mj.material("ground")
        mat.texrepeat = (1.0, 1.0)
        mat.texuniform = False
        mj.material("building").rgba = ROOF_RGBA
        aspect = config.width / config.height
        self.view_h = max(l2, l1 / aspect) * 1.04  # m of map across the frame's height
        top = max(city.tallest, mission.altitude) + 30.0
        mj.worldbody.add_camera(name="ortho", pos=(l1 / 2, l2 / 2, top), quat=(1, 0, 0, 0),
                                proj=mujoco.mjtProjection.mjPROJ_ORTHOGRAPHIC, fovy=self.view_h)
        # the world's lights already light the scene: a dim headlight keeps roofs from saturating
        mj.visual.headlight.ambient = (0.25, 0.25, 0.25)
        mj.visual.headlight.diffuse = (0.15, 0.15, 0.15)
        mj.visual.headlight.specular = (0.0, 0.0, 0.0)
        mj.visual.global_.offwidth = config.width
        mj.visual.global_.offheight = config.height
        mj.visual.map.zfar = max(200.0, 3.0 * top)
        paper = config.quality == "paper"
        mj.visual.quality.offsamples = 4 if paper else 0
        self.model = model = mj.compile()
        self.data = mujoco.MjData(model)
        self.tex_id = int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_TEXTURE, "ground"))
        adr = int(model.tex_adr[self.tex_id])
        nchannel = int(model.tex_nchannel[self.tex_id])
        self.tex_view = model.tex_data[adr:adr + self.tex_w * self.tex_h * nchannel].reshape(
            self.tex_h, self.tex_w, nchannel)
        self.qpos_adr = np.array([model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT,
                                                                        f"drone{i}/root")] for i in range(n)])
        self.drone_bodies = np.array([model.geom_bodyid[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM,
                                                                           f"drone{i}/hull")] for i in range(n)])
        self._gl = open_context(config.width, config.height)
        self.context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self.context)
        self.viewport = mujoco.MjrRect(0, 0, config.width, config.height)
        self.scene = mujoco.MjvScene(model, maxgeom=model.ngeom + 6 * n + 8000)
        flags = self.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 1 if paper else 0
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = 0
        self.option = mujoco.MjvOption()
        self.option.geomgroup[:] = 1  # buildings are in their own group (3)
        self.option.sitegroup[:] = 0
        self.camera = mujoco.MjvCamera()
        if config.camera == "top":
            self.camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
            self.camera.fixedcamid = int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "ortho"))
        else:
            # a free camera whose target is moved to the drone every frame
            self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE
            self.camera.distance = 14.0
            self.camera.elevation = -35.0
            self.camera.azimuth = 135.0
        self.pixels = np.empty((config.height, config.width, 3), dtype=np.uint8)
        self.colours = drone_colours(n)
        # frames go forward in time: the seen-so-far set is updated, not recomputed
        self._ever = np.zeros(len(log.points), dtype=bool)
        self._change = 0
        self._ever_tick = 0
        self._texel_of_point = self._texels(log.points)
        self._base_u8 = np.broadcast_to(_u8(GROUND_RGB), (self.tex_h, self.tex_w, 3)).copy()
        self._tinted = _u8((1 - REGION_TINT) * GROUND_RGB + REGION_TINT * self.colours)  # (n, 3)
        self._seen_u8 = _u8(SEEN_RGB)
        self._regions = self._region_setup()
        self._trails = _Trails(log) if config.trails else None
        self._last_texture: Any = None

    # -- geometry ---------------------------------------------------------------------------
    def project(self, xy: np.ndarray) -> np.ndarray:
        """(k, 2) map points to (k, 2) pixel (column, row) centres in the top view."""
        l1, l2 = self.extent
        w, h = self.config.width, self.config.height
        scale = h / self.view_h  # px per m
        col = (np.asarray(xy)[..., 0] - l1 / 2) * scale + w / 2 - 0.5
        row = (l2 / 2 - np.asarray(xy)[..., 1]) * scale + h / 2 - 0.5
        return np.stack([col, row], axis=-1)

    def _texels(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        l1, l2 = self.extent
        u = np.clip((xy[:, 0] / l1 * self.tex_w).astype(np.int64), 0, self.tex_w - 1)
        v = np.clip((xy[:, 1] / l2 * self.tex_h).astype(np.int64), 0, self.tex_h - 1)
        return v, u

    def _region_setup(self) -> Any:
        """None, or (cell of each texel (tex_h, tex_w), cell centres (c, 2), owner of each cell or None
        when the owners follow the drones (voronoi))."""
        planner = self.mission.planner
        if not self.config.regions or planner not in ("voronoi", "rectangular"):
            return None
        l1, l2 = self.extent
        # regions on a coarser grid than the texture: a cell is at most 1 m
        step = max(1, int(math.ceil(TEXELS_PER_METRE / 2)))
        gh, gw = -(-self.tex_h // step), -(-self.tex_w // step)
        ys = (np.arange(gh) + 0.5) * step / self.tex_h * l2
        xs = (np.arange(gw) + 0.5) * step / self.tex_w * l1
        grid = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
        v, u = np.mgrid[0:self.tex_h, 0:self.tex_w]
        cell = (v // step) * gw + u // step
        owner = None
        if planner == "rectangular":
            from planners import make_planner

            core = make_planner("rectangular", **dict(self.mission.planner_options)).core
            core.reset(self.spec_, self.log.start_positions, np.random.default_rng(0))
            rects = core.rects[core.assignment]  # (n, 4) the rectangle of each drone
            inside = ((grid[:, None, 0] >= rects[None, :, 0]) & (grid[:, None, 0] <= rects[None, :, 2])
                      & (grid[:, None, 1] >= rects[None, :, 1]) & (grid[:, None, 1] <= rects[None, :, 3]))
            owner = np.argmax(inside, axis=1)
        return cell, grid, owner

    # -- state at a tick ----------------------------------------------------------------------
    def _pose(self, tick: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        log = self.log
        if tick <= 0:
            n = log.n_agents
            return log.start_positions, np.tile([1.0, 0, 0, 0], (n, 1)), np.ones(n, dtype=bool)
        # the latest pose sample at or before `tick` (poses may be logged every few ticks)
        s = max(int(np.searchsorted(log.ticks, tick, side="right")) - 1, 0)
        return log.positions[s], log.quaternions[s], log.observing[s]

    def seen_so_far(self, tick: int) -> np.ndarray:
        log = self.log
        if tick < self._ever_tick:
            self._ever[:] = False
            self._change = 0
        while self._change < len(log.seen_ticks) and log.seen_ticks[self._change] <= tick:
            self._ever[log.seen_changes[self._change]] = True
            self._change += 1
        self._ever_tick = tick
        return self._ever

    def _texture(self, tick: int, positions: np.ndarray) -> np.ndarray:
        import mujoco

        if self._regions is None:
            texture = self._base_u8.copy()
        else:
            cell, grid, owner = self._regions
            if owner is None:  # voronoi: each cell goes to the nearest drone now
                p = positions[:, :2]
                # |g - p|^2 = |g|^2 - 2 g.p + |p|^2, and |g|^2 is the same for every drone
                owner = np.argmin((p * p).sum(axis=1)[None, :] - 2.0 * (grid @ p.T), axis=1)
            texture = self._tinted[owner[cell]]
        if self.config.points:
            v, u = self._texel_of_point
            ever = self.seen_so_far(tick)
            vv, uu = v[ever], u[ever]
            # two texels square, so a dot survives the texture's filtering
            u1, v1 = np.minimum(uu + 1, self.tex_w - 1), np.minimum(vv + 1, self.tex_h - 1)
            for rows, cols in ((vv, uu), (vv, u1), (v1, uu), (v1, u1)):
                texture[rows, cols] = self._seen_u8
        # images here have row v at y = (v + 0.5) / tex_h * L2; MuJoCo puts texture row 0 at the plane's +y edge
        self.tex_view[..., :3] = texture[::-1]
        mujoco.mjr_uploadTexture(self.model, self.context, self.tex_id)
        return texture

    # -- drawing ------------------------------------------------------------------------------
    def frame(self, tick: int) -> np.ndarray:
        """The (height, width, 3) uint8 image of the run at the end of `tick` (0: the start)."""
        import mujoco

        model, data, scene = self.model, self.data, self.scene
        positions, quats, observing = self._pose(tick)
        for i, adr in enumerate(self.qpos_adr):
            data.qpos[adr:adr + 3] = positions[i]
            data.qpos[adr + 3:adr + 7] = quats[i]
        mujoco.mj_kinematics(model, data)
        mujoco.mj_camlight(model, data)
        self._texture(tick, positions)
        if self.config.camera == "chase":
            self.camera.lookat[:] = positions[self.config.drone]
        mujoco.mjv_updateScene(model, data, self.option, None, self.camera, mujoco.mjtCatBit.mjCAT_ALL, scene)
        if self.config.footprints:
            self._discs(positions, observing)
        if self._trails is not None:
            self._trails.draw(scene, tick, positions, self.colours, max(2.0, self.config.height / 300.0))
        mujoco.mjr_render(self.viewport, scene, self.context)
        if self.config.caption:
            mujoco.mjr_overlay(mujoco.mjtFont.mjFONT_NORMAL, mujoco.mjtGridPos.mjGRID_TOPLEFT, self.viewport,
                               self.caption(tick), "", self.context)
        mujoco.mjr_readPixels(self.pixels, None, self.viewport, self.context)
        return self.pixels[::-1]

    def caption(self, tick: int) -> str:
        c = self.mission
        covered = 100.0 * self.seen_so_far(tick).mean() if tick > 0 else 0.0
        return (f"{c.planner}   {c.city}   n = {self.log.n_agents}   t = {tick * c.tick:6.1f} s   "
                f"coverage {covered:5.1f} %")

    def _discs(self, positions: np.ndarray, observing: np.ndarray) -> None:
        import mujoco

        scene = self.scene
        tan_half, offset = self.spec_.tan_half_fov, self.spec_.camera_offset
        eye = np.eye(3).ravel()
        for i, p in enumerate(positions):
            # a drone out of its band or tilted sees nothing: no footprint to draw
            radius = max((p[2] + offset) * tan_half, 0.0)
            if not observing[i] or radius <= 0:
                continue
            if scene.ngeom >= scene.maxgeom:
                break
            g = scene.geoms[scene.ngeom]
            rgba = np.array([*self.colours[i], 0.45], dtype=np.float32)
            mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_CYLINDER, np.array([radius, radius, 0.02]),
                                np.array([p[0], p[1], 0.03]), eye, rgba)
            g.size[:] = (radius, radius, 0.02)
            scene.ngeom += 1

    def close(self) -> None:
        if self._gl is not None:
            self.context.free()
            self._gl.free()
            self._gl = None


def _u8(rgb: np.ndarray) -> np.ndarray:
    return (np.clip(np.asarray(rgb, dtype=float), 0.0, 1.0) * 255).round().astype(np.uint8)


class _Trails:
    """Every drone's path as simplified line segments, each of one observing state."""

    def __init__(self, log: Any) -> None:
        import shapely

        starts, ends, t0, t1, flags, drones = [], [], [], [], [], []
        n = log.n_agents
        ticks = log.ticks
        for i in range(n):
            path = np.vstack([log.start_positions[i][None], log.positions[:, i]])  # sample s is tick s
            tick_of = np.concatenate([[0], ticks])
            obs = log.observing[:, i]
            # runs of one observing state; a run's segments end at its ticks, the first starts one before
            breaks = np.flatnonzero(np.diff(obs.astype(np.int8))) + 1
            for a, b in zip(np.concatenate([[0], breaks]), np.concatenate([breaks, [len(obs)]])):
                idx = np.arange(a, b + 1)  # path samples a .. b: ticks a .. b (sample 0 = start)
                if len(idx) > 2:
                    # simplified in the map plane; the sample index rides along as z
                    line = shapely.LineString(np.column_stack([path[idx, :2], idx]))
                    at = shapely.get_coordinates(shapely.simplify(line, TRAIL_TOLERANCE),
                                                 include_z=True)[:, 2].round().astype(np.int64)
                else:
                    at = idx
                kept = path[at]
                for k in range(len(kept) - 1):
                    starts.append(kept[k])
                    ends.append(kept[k + 1])
                    t0.append(tick_of[at[k]])
                    t1.append(tick_of[at[k + 1]])
                    flags.append(bool(obs[a]))
                    drones.append(i)
        self.starts = np.array(starts).reshape(-1, 3)
        self.ends = np.array(ends).reshape(-1, 3)
        self.t0 = np.array(t0, dtype=np.int64)
        self.t1 = np.array(t1, dtype=np.int64)
        self.observing = np.array(flags, dtype=bool)
        self.drone = np.array(drones, dtype=np.int64)

    def segments(self, tick: int, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(starts, ends, observing, drone) of the path flown by the end of `tick`; the segment
        in progress ends at the drone's position."""
        live = self.t0 < tick
        starts, ends = self.starts[live], self.ends[live].copy()
        partial = self.t1[live] > tick
        ends[partial] = positions[self.drone[live][partial]]
        return starts, ends, self.observing[live], self.drone[live]

    def draw(self, scene: Any, tick: int, positions: np.ndarray, colours: np.ndarray, width: float) -> None:
        import mujoco

        starts, ends, observing, drone = self.segments(tick, positions)
        rgba = np.ones((len(starts), 4), dtype=np.float32)
        rgba[:, :3] = np.where(observing[:, None], colours[drone], NOT_OBSERVING_RGB)
        zero3, eye = np.zeros(3), np.eye(3).ravel()
        line = mujoco.mjtGeom.mjGEOM_LINE
        for k in range(len(starts)):
            if scene.ngeom >= scene.maxgeom:
                break
            g = scene.geoms[scene.ngeom]
            mujoco.mjv_initGeom(g, line, zero3, zero3, eye, rgba[k])
            mujoco.mjv_connector(g, line, width, starts[k], ends[k])
            g.emission = 1.0  # unlit: a trail shows its colour exactly, from any view
            g.specular = 0.0
            scene.ngeom += 1
