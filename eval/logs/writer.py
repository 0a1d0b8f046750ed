"""`MissionLog`: a `TickObserver` that streams a mission into `DIR/run.mcap` as it flies.

The file is chunked and compressed by the `mcap` library (a chunk is written, and its
memory freed, every `chunk_size` bytes of messages), so memory stays flat however long the
mission runs, and a run killed mid-way leaves a file that reads up to its last whole chunk.

Channels (log time = simulated time, ns from the start):

| topic                    | schema               | rate                  |
| ------------------------ | -------------------- | --------------------- |
| `/city`                  | foxglove.SceneUpdate | once: ground, buildings |
| `/tf`                    | foxglove.FrameTransforms | every `log_pose_every` ticks: world -> droneI |
| `/drones/state`          | foxglove.PointCloud  | every `log_pose_every` ticks, sent in batches of 10 ticks: one point per drone and tick with its target, observing and failed flags, thrust impulse and target clips |
| `/drones`                | foxglove.SceneUpdate | bodies once (frame-locked); target spheres and footprint discs (green observing, red not) every `log_scene_every` ticks |
| `/coverage/seen_changes` | foxglove.PointCloud  | every tick, sent in batches of 10 ticks: the points that came into (seen=1) or left (seen=0) view, and the tick |
| `/coverage/grid`         | foxglove.Grid        | every `grid_every` ticks: percent of each cell's points seen so far |
| `/metrics`               | JSON (urbansim.Metrics) | every `metrics_every` ticks: the time-series row |
| `/events`                | foxglove.Event       | each contact and failure, its fields as metadata |
| `/log`                   | foxglove.Log         | the same events as text, for the Log panel |

Metadata `urbansim.run` holds the mission config, these log settings and the versions;
attachments `city.json` and `points.npy` hold the map and the sampled ground points, so a
log alone rebuilds its run (`eval.logs.reader`).
"""

from __future__ import annotations

import io
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from urbansim.city import Building, City
from urbansim.config import Config, param
from urbansim.errors import ConfigError

LOG_FILE = "run.mcap"
FORMAT = "urbansim.log/1"
WORLD_FRAME = "world"
# the exact per-tick records go out in batches of this many ticks: one message a batch
# instead of one a tick keeps the log's cost a few percent of a tick (benchmarks/bench_logging.py)
RECORD_BATCH = 10
# one point per changed ground point: where it is, which it is, seen (1) or no longer (0), when
SEEN_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("index", "<u4"), ("seen", "u1"),
                       ("tick", "<u4")])
# one point per drone and tick: float32 x, y, z for the 3D panel; the exact record beside
STATE_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("tick", "<u4"), ("agent", "<u4"),
                        ("target_x", "<f8"), ("target_y", "<f8"), ("target_z", "<f8"), ("impulse", "<f8"),
                        ("observing", "u1"), ("failed", "u1"), ("target_clips", "<u4"), ("mode", "u1")])
NO_MODE = 255  # the `mode` of a drone whose planner gives no flight mode
_NUMERIC = {"<f4": "FLOAT32", "<f8": "FLOAT64", "|u1": "UINT8", "<u4": "UINT32"}
GRID_NO_POINTS = 255  # a grid cell that holds no sampled point (under a roof)
MAX_GRID_CELLS = 1_000_000  # cells of the coverage-map grid: a 2000 m map at the default 2 m cell


@dataclass(frozen=True)
class LogConfig(Config):
    """What `urbansim run` records in DIR/run.mcap, and how often."""

    log: bool = param(True, doc="write DIR/run.mcap, the flight log that opens in Foxglove")
    log_pose_every: int = param(1, "ticks", low=1, high=1_000_000,
                                doc="ticks between logged poses, targets, footprints and observing flags "
                                    "(1 keeps the log exact enough to recompute the metrics)")
    log_scene_every: int = param(10, "ticks", low=1, high=1_000_000,
                                 doc="ticks between target spheres and footprint discs in the 3D scene")
    log_grid_every: int = param(10, "ticks", low=1, high=1_000_000, doc="ticks between coverage-map grids")
    log_metrics_every: int = param(10, "ticks", low=1, high=1_000_000, doc="ticks between logged metric rows")
    log_grid_cell: float = param(2.0, "m", low=0.1, high=100.0, doc="coverage-map cell size")
    log_chunk_kib: int = param(1024, "KiB", low=16, high=65536,
                               doc="MCAP chunk size: a killed run loses at most its last chunk")

    def check_map(self, extent: tuple[float, float]) -> None:
        """Raise ConfigError unless the coverage-map grid over a map of `extent` (m) stays
        within `MAX_GRID_CELLS` (its arrays and every logged grid scale with the cells)."""
        if not self.log:
            return
        cols, rows = (max(1, math.ceil(v / self.log_grid_cell)) for v in extent)
        if cols * rows > MAX_GRID_CELLS:
            finest = math.sqrt(extent[0] * extent[1] / MAX_GRID_CELLS)
            raise ConfigError("log_grid_cell", f"{self.log_grid_cell:g} m over this {extent[0]:g} x {extent[1]:g} m "
                                               f"map makes {cols} x {rows} cells; at most {MAX_GRID_CELLS} cells "
                                               f"are allowed: use a cell of at least {math.ceil(finest * 10) / 10:g} m")


class _WriteThrough:
    """A file the MCAP writer writes straight through to the OS (the library would put a
    buffer in front of a raw file, and never flush it)."""

    def __init__(self, raw: Any) -> None:
        self.raw = raw

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        done = 0
        while done < len(view):
            done += self.raw.write(view[done:])
        return done

    def tell(self) -> int:
        return self.raw.tell()

    def flush(self) -> None:
        pass

    def close(self) -> None:
        self.raw.close()


def _pb() -> Any:
    """The Foxglove protobuf modules, imported on first use (they cost ~0.1 s)."""
    from foxglove_schemas_protobuf import (Color_pb2, CubePrimitive_pb2, CylinderPrimitive_pb2, Event_pb2,
                                           FrameTransforms_pb2, Grid_pb2, KeyValuePair_pb2, Log_pb2,
                                           PackedElementField_pb2, PointCloud_pb2, SceneEntity_pb2, SceneUpdate_pb2,
                                           SpherePrimitive_pb2, TriangleListPrimitive_pb2)

    class NS:
        pass
    ns = NS()
    for mod in (Color_pb2, CubePrimitive_pb2, CylinderPrimitive_pb2, Event_pb2, FrameTransforms_pb2, Grid_pb2,
                KeyValuePair_pb2, Log_pb2, PackedElementField_pb2, PointCloud_pb2, SceneEntity_pb2, SceneUpdate_pb2,
                SpherePrimitive_pb2, TriangleListPrimitive_pb2):
        for name in dir(mod):
            if not name.startswith("_") and name[0].isupper():
                setattr(ns, name, getattr(mod, name))
    return ns


# matplotlib's tab10 without its red (red marks a drone that is not observing), then lighter shades
_PALETTE = ("1f77b4", "ff7f0e", "2ca02c", "9467bd", "8c564b", "e377c2", "7f7f7f", "bcbd22", "17becf",
            "aec7e8", "ffbb78", "98df8a", "c5b0d5", "c49c94", "f7b6d2", "c7c7c7", "dbdb8d", "9edae5")


def drone_colours(n: int) -> np.ndarray:
    """(n, 3) RGB in [0, 1]: one distinct colour per drone, none of them red."""
    rgb = np.array([[int(h[k:k + 2], 16) / 255.0 for k in (0, 2, 4)] for h in _PALETTE])
    return rgb[np.arange(n) % len(rgb)]


def height_colours(city: City) -> np.ndarray:
    """(n_buildings, 3) RGB in [0, 1]: light grey for the lowest roofs to dark slate for the tallest."""
    heights = np.array([b.height for b in city.buildings], dtype=float)
    share = (heights / (city.tallest if city.tallest > 0 else 1.0))[:, None]
    return (1.0 - share) * np.array([0.80, 0.80, 0.78]) + share * np.array([0.30, 0.34, 0.42])


def prism_triangles(building: Building) -> np.ndarray:
    """(k, 3, 3) triangles in ENU m of a convex footprint's prism: roof fan, floor fan, walls."""
    xy = np.asarray(building.footprint, dtype=float)
    k, h = len(xy), building.height
    bottom = np.column_stack([xy, np.zeros(k)])
    top = np.column_stack([xy, np.full(k, h)])
    tris = []
    for i in range(1, k - 1):
        tris.append((top[0], top[i], top[i + 1]))
        tris.append((bottom[0], bottom[i + 1], bottom[i]))
    for i in range(k):
        j = (i + 1) % k
        tris.append((bottom[i], bottom[j], top[j]))
        tris.append((bottom[i], top[j], top[i]))
    return np.array(tris, dtype=float)


class MissionLog:
    """Streams a mission into an MCAP file. `start(mission)` before the first tick, `close()` at the end."""

    def __init__(self, path: str | Path | None, config: LogConfig = LogConfig(), sink: Any = None) -> None:
        """`sink`, instead of a file at `path`: anything with the mcap Writer's start,
        register_schema, register_channel, add_message, add_metadata, add_attachment and finish."""
        self.path = Path(path) if path is not None else None
        self._sink = sink
        self.config = config.validate()
        self._writer: Any = None
        self._file: Any = None
        self._pb: Any = None

    # -- set-up ---------------------------------------------------------------------------
    def start(self, mission: Any, extra_metadata: dict[str, str] | None = None) -> None:
        """Open the file and write the static part. `mission` is an `eval.mission.Mission`
        (its spec, world, metrics and guard are read); `extra_metadata` joins `urbansim.run`."""
        from mcap.writer import CompressionType, Writer

        from eval.logs.schemas import METRICS_SCHEMA_NAME, file_descriptor_set, metrics_json_schema

        self._pb = pb = _pb()
        self.mission = mission
        spec, world = mission.spec, mission.world
        self.n = world.n_agents
        self.points = np.asarray(mission.metrics.points, dtype=float)
        self.tick_ns = spec.tick * 1e9
        self.tan_half = spec.tan_half_fov
        self.offset = spec.camera_offset
        self.colours = drone_colours(self.n)
        if self._sink is not None:
            w = self._writer = self._sink  # the same channels, served live (eval.logs.live)
        else:
            try:
                # unbuffered: each finished chunk reaches the OS at once, so a killed run keeps it
                self._file = _WriteThrough(open(self.path, "wb", buffering=0))
            except OSError as exc:
                raise ConfigError("out", f"cannot write {str(self.path)!r}: {exc.strerror or exc}") from None
            w = self._writer = Writer(self._file, chunk_size=self.config.log_chunk_kib * 1024,
                                      compression=CompressionType.LZ4)
        w.start(profile="", library=f"urbansim {FORMAT}")
        schema_ids: dict[str, int] = {}

        def channel(topic: str, message_type: Any) -> int:
            name = message_type.DESCRIPTOR.full_name
            if name not in schema_ids:
                schema_ids[name] = w.register_schema(name=name, encoding="protobuf",
                                                     data=file_descriptor_set(message_type.DESCRIPTOR))
            return w.register_channel(topic=topic, message_encoding="protobuf", schema_id=schema_ids[name])

        self.ch_city = channel("/city", pb.SceneUpdate)
        self.ch_tf = channel("/tf", pb.FrameTransforms)
        self.ch_drones = channel("/drones", pb.SceneUpdate)
        self.ch_state = channel("/drones/state", pb.PointCloud)
        self.ch_seen = channel("/coverage/seen_changes", pb.PointCloud)
        self.ch_grid = channel("/coverage/grid", pb.Grid)
        self.ch_events = channel("/events", pb.Event)
        self.ch_log = channel("/log", pb.Log)
        self.metric_names = list(mission.metrics.row(0))
        metrics_schema = w.register_schema(name=METRICS_SCHEMA_NAME, encoding="jsonschema",
                                           data=metrics_json_schema(self.metric_names))
        self.ch_metrics = w.register_channel(topic="/metrics", message_encoding="json", schema_id=metrics_schema)

        run = {"format": FORMAT, "config": json.dumps(mission.config.to_dict()),
               "log": json.dumps(self.config.to_dict()),
               "n_agents": str(self.n), "n_points": str(len(self.points)), "tick": repr(spec.tick),
               "footprint_radius": repr(spec.footprint_radius),
               "start_positions": json.dumps(world.start_positions.tolist()),
               # what the planner planned (known once it is reset), for the metrics rebuilt from the log
               "planner_report": json.dumps(mission.planner.report()), **(extra_metadata or {})}
        w.add_metadata("urbansim.run", run)
        w.add_attachment(0, 0, "city.json", "application/json", spec.city.to_json().encode())
        buffer = io.BytesIO()
        np.save(buffer, self.points, allow_pickle=False)
        w.add_attachment(0, 0, "points.npy", "application/x-npy", buffer.getvalue())

        self._prev_seen = np.zeros(len(self.points), dtype=bool)
        self._ever = np.zeros(len(self.points), dtype=bool)
        self._grid_setup(spec.city.extent)
        self._seen_xyz = np.zeros((len(self.points), 3), dtype=np.float32)
        self._seen_xyz[:, :2] = self.points
        from eval.logs.wire import FrameTransformsEncoder

        self._scene: Any = None
        self._last_ns = 0
        self._tf = FrameTransformsEncoder(WORLD_FRAME, [f"drone{i}" for i in range(self.n)])
        self._state = np.zeros((RECORD_BATCH, self.n), dtype=STATE_DTYPE)
        self._state["agent"] = np.arange(self.n)
        # kept in plain arrays each tick (one copy per quantity), packed into the record at a flush
        self._rows_pos = np.zeros((RECORD_BATCH, self.n, 3))
        self._rows_target = np.zeros((RECORD_BATCH, self.n, 3))
        self._rows_impulse = np.zeros((RECORD_BATCH, self.n))
        self._rows_flags = np.zeros((RECORD_BATCH, 2, self.n), dtype=bool)
        self._rows_clips = np.zeros((RECORD_BATCH, self.n), dtype=np.int64)
        self._rows_mode = np.full((RECORD_BATCH, self.n), NO_MODE, dtype=np.uint8)
        self._rows_tick = np.zeros(RECORD_BATCH, dtype=np.int64)
        self._state_rows = 0
        self._state_cloud = self._cloud(STATE_DTYPE)
        self._seen_cloud = self._cloud(SEEN_DTYPE)
        self._seen_batch: list[tuple[int, np.ndarray, np.ndarray]] = []
        self._seen_batch_start = 1
        self._write(self.ch_city, 0, self._city_scene(spec.city))
        self._write(self.ch_drones, 0, self._drone_bodies())

    def _cloud(self, dtype: np.dtype) -> Any:
        pb = self._pb
        cloud = pb.PointCloud(frame_id=WORLD_FRAME, point_stride=dtype.itemsize)
        cloud.pose.orientation.w = 1.0
        for name in dtype.names:
            field_type, offset = dtype.fields[name][:2]
            cloud.fields.add(name=name, offset=offset,
                             type=pb.PackedElementField.NumericType.Value(_NUMERIC[field_type.str]))
        return cloud

    def _write(self, channel: int, log_ns: int, message: Any) -> None:
        data = message.SerializeToString()
        self._writer.add_message(channel_id=channel, log_time=log_ns, publish_time=log_ns, data=data)

    def _colour(self, r: float, g: float, b: float, a: float = 1.0) -> Any:
        return self._pb.Color(r=r, g=g, b=b, a=a)

    def _city_scene(self, city: City) -> Any:
        pb = self._pb
        entity = pb.SceneEntity(frame_id=WORLD_FRAME, id="city")
        l1, l2 = city.extent
        ground = entity.cubes.add()
        ground.pose.position.x, ground.pose.position.y, ground.pose.position.z = l1 / 2, l2 / 2, -0.05
        ground.pose.orientation.w = 1.0
        ground.size.x, ground.size.y, ground.size.z = l1, l2, 0.1
        ground.color.CopyFrom(self._colour(0.42, 0.45, 0.40))
        colours = height_colours(city)
        for i, b in enumerate(city.buildings):
            rgb = colours[i]
            if b.is_axis_aligned_box:
                x0, y0, x1, y1 = b.bounds
                cube = entity.cubes.add()
                cube.pose.position.x, cube.pose.position.y, cube.pose.position.z = (x0 + x1) / 2, (y0 + y1) / 2, \
                    b.height / 2
                cube.pose.orientation.w = 1.0
                cube.size.x, cube.size.y, cube.size.z = x1 - x0, y1 - y0, b.height
                cube.color.CopyFrom(self._colour(*rgb[:3]))
            else:
                tri = entity.triangles.add()
                tri.pose.orientation.w = 1.0
                tri.color.CopyFrom(self._colour(*rgb[:3]))
                for v in prism_triangles(b).reshape(-1, 3):
                    p = tri.points.add()
                    p.x, p.y, p.z = float(v[0]), float(v[1]), float(v[2])
            entity.metadata.add(key=f"building{i}", value=f"height {b.height:g} m")
        return pb.SceneUpdate(entities=[entity])

    def _drone_bodies(self) -> Any:
        pb = self._pb
        update = pb.SceneUpdate()
        for i in range(self.n):
            e = update.entities.add(frame_id=f"drone{i}", id=f"drone{i}/body", frame_locked=True)
            cube = e.cubes.add()
            cube.pose.orientation.w = 1.0
            cube.size.x, cube.size.y, cube.size.z = 0.6, 0.6, 0.12
            cube.color.CopyFrom(self._colour(*self.colours[i]))
        return update

    def _grid_setup(self, extent: tuple[float, float]) -> None:
        cell = self.config.log_grid_cell
        self._cols = max(1, math.ceil(extent[0] / cell))
        self._rows = max(1, math.ceil(extent[1] / cell))
        cx = np.clip((self.points[:, 0] / cell).astype(np.int64), 0, self._cols - 1)
        cy = np.clip((self.points[:, 1] / cell).astype(np.int64), 0, self._rows - 1)
        self._cell_of = cy * self._cols + cx
        self._cell_count = np.bincount(self._cell_of, minlength=self._rows * self._cols)
        self._cell_covered = np.zeros(self._rows * self._cols, dtype=np.int64)

    # -- streaming ------------------------------------------------------------------------
    def on_tick(self, state: Any) -> None:
        if self._writer is None:
            raise RuntimeError("MissionLog.start(mission) must run before the first tick")
        k = state.ticks
        t_ns = self._last_ns = round(k * self.tick_ns)
        cfg = self.config
        seen = state.seen
        if seen is not None:
            changed = np.flatnonzero(seen != self._prev_seen)
            if changed.size:
                now = seen[changed]
                self._seen_batch.append((k, changed, now))
                np.copyto(self._prev_seen, seen)
                first = changed[now & ~self._ever[changed]]
                if first.size:
                    self._ever[first] = True
                    np.add.at(self._cell_covered, self._cell_of[first], 1)
        if k - self._seen_batch_start + 1 >= RECORD_BATCH:
            self._flush_seen(t_ns, k)
        if k % cfg.log_pose_every == 0 or k == 1:
            data = self._tf.encode(t_ns, state.positions, state.quaternions)
            self._writer.add_message(channel_id=self.ch_tf, log_time=t_ns, publish_time=t_ns, data=data)
            self._record(state, k, t_ns)
        if k % cfg.log_scene_every == 0 or k == 1:
            self._writer.add_message(channel_id=self.ch_drones, log_time=t_ns, publish_time=t_ns,
                                     data=self._drone_scene(state, t_ns))
        if k % cfg.log_grid_every == 0:
            self._write(self.ch_grid, t_ns, self._grid(t_ns))
        for c in state.new_contacts:
            self._event(t_ns, c.time, {"kind": "contact", "agent": str(c.agent), "other": c.other,
                                       "other_index": str(c.other_index)},
                        f"drone {c.agent} touched {c.other}" + (f" {c.other_index}" if c.other_index >= 0 else ""),
                        level=3)
        for f in state.new_failures:
            self._event(t_ns, f.time, {"kind": "failure", "agent": str(f.agent), "reason": f.reason},
                        f"drone {f.agent} failed: {f.reason}", level=4)
        if k % cfg.log_metrics_every == 0:
            series = self.mission.metrics.timeseries
            # the metrics observer ran first this tick; its row for this tick, when it kept one
            row = series[-1] if series and series[-1]["ticks"] == k else self.mission.metrics.row(k)
            self._writer.add_message(channel_id=self.ch_metrics, log_time=t_ns, publish_time=t_ns,
                                     data=json.dumps(row).encode())

    def _stamp(self, message: Any, t_ns: int) -> None:
        message.timestamp.seconds, message.timestamp.nanos = divmod(t_ns, 1_000_000_000)

    def _flush_seen(self, t_ns: int, k: int) -> None:
        """One message for the seen-point changes of ticks `_seen_batch_start`..k."""
        if self._seen_batch:
            count = sum(len(c) for _, c, _ in self._seen_batch)
            record = np.zeros(count, dtype=SEEN_DTYPE)
            at = 0
            for tick, changed, now in self._seen_batch:
                part = record[at:at + len(changed)]
                part["x"] = self._seen_xyz[changed, 0]
                part["y"] = self._seen_xyz[changed, 1]
                part["index"] = changed
                part["seen"] = now
                part["tick"] = tick
                at += len(changed)
            cloud = self._seen_cloud
            cloud.data = record.tobytes()
            self._stamp(cloud, t_ns)
            self._write(self.ch_seen, t_ns, cloud)
            self._seen_batch = []
        self._seen_batch_start = k + 1

    def _record(self, state: Any, k: int, t_ns: int) -> None:
        """Keep this tick's exact per-drone record; one message per `RECORD_BATCH` rows."""
        j = self._state_rows
        self._rows_pos[j] = state.positions
        self._rows_target[j] = state.targets.position
        self._rows_impulse[j] = state.impulse
        self._rows_flags[j, 0] = state.observing
        self._rows_flags[j, 1] = state.failed
        self._rows_clips[j] = self.mission.guard.clipped
        self._rows_mode[j] = NO_MODE if state.targets.mode is None else state.targets.mode
        self._rows_tick[j] = k
        self._state_rows = j + 1
        if self._state_rows == RECORD_BATCH:
            self._flush_records(t_ns)

    def _flush_records(self, t_ns: int) -> None:
        rows = self._state_rows
        if not rows:
            return
        r = self._state[:rows]
        pos, target = self._rows_pos[:rows], self._rows_target[:rows]
        r["x"], r["y"], r["z"] = pos[..., 0], pos[..., 1], pos[..., 2]
        r["tick"] = self._rows_tick[:rows, None]
        r["target_x"], r["target_y"], r["target_z"] = target[..., 0], target[..., 1], target[..., 2]
        r["impulse"] = self._rows_impulse[:rows]
        r["observing"] = self._rows_flags[:rows, 0]
        r["failed"] = self._rows_flags[:rows, 1]
        r["target_clips"] = self._rows_clips[:rows]
        r["mode"] = self._rows_mode[:rows]
        cloud = self._state_cloud
        cloud.data = r.tobytes()
        self._stamp(cloud, t_ns)
        self._write(self.ch_state, t_ns, cloud)
        self._state_rows = 0

    # per drone: target x, y, z; footprint centre x, y; diameter (twice); colour r, g, b
    _SCENE_SLOTS = 9
    GREEN = (0.15, 0.75)  # r, g; blue stays 0.25: green observing, red not
    RED = (0.9, 0.1)

    def _scene_template(self, values: np.ndarray) -> Any:
        """The /drones update with `values` (n * 9) in its slots; built once, rewritten in place."""
        pb = self._pb
        v = values.reshape(self.n, self._SCENE_SLOTS)
        update = pb.SceneUpdate()
        for i in range(self.n):
            # no timestamp: the entities are in the root frame, and the bytes stay the same length
            e = update.entities.add(frame_id=WORLD_FRAME, id=f"drone{i}")
            sphere = e.spheres.add()
            sphere.pose.position.x, sphere.pose.position.y, sphere.pose.position.z = v[i, 0], v[i, 1], v[i, 2]
            sphere.pose.orientation.w = 1.0
            sphere.size.x = sphere.size.y = sphere.size.z = 0.4
            sphere.color.CopyFrom(self._colour(*self.colours[i], 0.8))
            disc = e.cylinders.add()
            disc.pose.position.x, disc.pose.position.y, disc.pose.position.z = v[i, 3], v[i, 4], 0.03
            disc.pose.orientation.w = 1.0
            disc.size.x, disc.size.y, disc.size.z = v[i, 5], v[i, 6], 0.05
            disc.bottom_scale = disc.top_scale = 1.0
            disc.color.r, disc.color.g, disc.color.b, disc.color.a = v[i, 7], v[i, 8], 0.25, 0.45
        return update

    def _drone_scene(self, state: Any, t_ns: int) -> bytes:
        if self._scene is None:
            from eval.logs.wire import DoubleSlots
            self._scene = DoubleSlots(self._scene_template, self.n * self._SCENE_SLOTS)
            self._scene_values = np.zeros((self.n, self._SCENE_SLOTS))
        v = self._scene_values
        v[:, 0:3] = state.targets.position
        v[:, 3:5] = state.positions[:, :2]
        v[:, 5] = v[:, 6] = 2.0 * np.maximum((state.positions[:, 2] + self.offset) * self.tan_half, 0.0)
        observing = state.observing[:, None]
        v[:, 7:9] = np.where(observing, self.GREEN[:2], self.RED[:2])
        return self._scene.encode(v)

    def _grid(self, t_ns: int) -> Any:
        pb = self._pb
        covered = self._cell_covered
        percent = np.full(self._rows * self._cols, GRID_NO_POINTS, dtype=np.uint8)
        has = self._cell_count > 0
        percent[has] = np.round(100.0 * covered[has] / self._cell_count[has]).astype(np.uint8)
        cell = self.config.log_grid_cell
        grid = pb.Grid(frame_id=WORLD_FRAME, column_count=self._cols, row_stride=self._cols, cell_stride=1,
                       data=percent.tobytes())
        self._stamp(grid, t_ns)
        grid.pose.orientation.w = 1.0
        grid.pose.position.z = 0.01
        grid.cell_size.x = grid.cell_size.y = cell
        grid.fields.add(name="covered_percent", offset=0, type=pb.PackedElementField.NumericType.Value("UINT8"))
        return grid

    def _event(self, t_ns: int, time: float, fields: dict[str, str], text: str, level: int) -> None:
        pb = self._pb
        event = pb.Event()
        sec, nanos = divmod(t_ns, 1_000_000_000)
        event.start_time.seconds = event.end_time.seconds = sec
        event.start_time.nanos = event.end_time.nanos = nanos
        event.metadata.add(key="time", value=repr(float(time)))
        for key, value in fields.items():
            event.metadata.add(key=key, value=value)
        self._write(self.ch_events, t_ns, event)
        log = pb.Log(level=level, message=text, name="urbansim")
        self._stamp(log, t_ns)
        self._write(self.ch_log, t_ns, log)

    # -- end ------------------------------------------------------------------------------
    def close(self, final: dict[str, Any] | None = None) -> None:
        """Finish the file (summary and index); `final` metrics go in as metadata for a person to read."""
        if self._writer is None:
            return
        try:
            last = self._last_ns
            self._flush_records(last)
            self._flush_seen(last, 0)
            if final is not None:
                self._writer.add_metadata("urbansim.result", {k: json.dumps(v) for k, v in final.items()})
            self._writer.finish()
        finally:
            if self._file is not None:
                self._file.close()
            self._writer = None
