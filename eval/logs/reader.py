"""Rebuild a run from its `run.mcap`: poses, targets, observing flags, seen points, events.

`read_log(path)` streams the file record by record (no index needed), so a log whose run was
killed reads up to its last whole chunk (`allow_truncated=True`); `recompute_metrics(log)`
feeds the logged ticks through the same `CoverageMetrics` the run used and returns the
`metrics` block of its `metrics.json`, equal to it value for value.
"""

from __future__ import annotations

import io
import json
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from eval.logs.writer import FORMAT, LOG_FILE
from urbansim.errors import ConfigError
from urbansim.protocols import ContactEvent, FailureEvent



@dataclass
class RunLog:
    """A run as its log holds it. Per-sample arrays have the sample on axis 0, the drone on axis 1."""

    path: Path
    metadata: dict[str, dict[str, str]]
    config: dict[str, Any]               # the MissionConfig, as metrics.json's "config"
    log_config: dict[str, Any]
    city: Any                            # urbansim.city.City
    points: np.ndarray                   # (m, 2) m, the sampled ground points
    start_positions: np.ndarray          # (n, 3) m
    ticks: np.ndarray                    # (T,) tick index of each pose sample
    positions: np.ndarray                # (T, n, 3) m
    quaternions: np.ndarray              # (T, n, 4) (w, x, y, z)
    targets: np.ndarray                  # (T, n, 3) m
    observing: np.ndarray                # (T, n) bool
    failed: np.ndarray                   # (T, n) bool
    impulse: np.ndarray                  # (T, n) N s
    target_clips: np.ndarray             # (T, n) cumulative
    seen_ticks: np.ndarray               # (C,) ticks with a change in the seen points
    seen_changes: list[np.ndarray]       # C arrays of point indices that flipped that tick
    contacts: list[tuple[int, ContactEvent]] = field(default_factory=list)   # (tick, event)
    failures: list[tuple[int, FailureEvent]] = field(default_factory=list)   # (tick, event)
    metric_rows: list[dict[str, Any]] = field(default_factory=list)
    truncated: bool = False              # the file ends before its summary: the run was killed
    modes: np.ndarray | None = None      # (T, n) flight mode index (urbansim.protocols.MODES), 255: none

    @property
    def n_agents(self) -> int:
        return int(self.start_positions.shape[0])

    @property
    def last_tick(self) -> int:
        return int(self.ticks[-1]) if len(self.ticks) else 0

    @property
    def tick(self) -> float:
        return float(self.config["tick"])

    def iter_seen(self, upto: int | None = None) -> Iterator[tuple[int, np.ndarray]]:
        """(tick, seen (m,) bool) for every tick 1..upto (default: the last pose sample); the array is reused."""
        upto = self.last_tick if upto is None else upto
        seen = np.zeros(len(self.points), dtype=bool)
        c = 0
        for k in range(1, upto + 1):
            while c < len(self.seen_ticks) and self.seen_ticks[c] == k:
                seen[self.seen_changes[c]] ^= True
                c += 1
            yield k, seen

    def seen_so_far(self, tick: int) -> np.ndarray:
        """(m,) bool: points seen at least once by the end of `tick`."""
        ever = np.zeros(len(self.points), dtype=bool)
        for c, k in enumerate(self.seen_ticks):
            if k > tick:
                break
            ever[self.seen_changes[c]] = True  # a flip by tick k is either a first sight or follows one
        return ever


def log_path(run: str | Path) -> Path:
    """A run folder's log, or the log file itself; ConfigError when there is none."""
    path = Path(run)
    if path.is_dir():
        path = path / LOG_FILE
        if not path.is_file():
            raise ConfigError("run", f"{str(path.parent)!r} holds no {LOG_FILE} (was it run with --no-log?)")
    elif not path.is_file():
        raise ConfigError("run", f"{str(path)!r} is neither a run folder nor a log file")
    return path


def read_log(run: str | Path, allow_truncated: bool = False) -> RunLog:
    """Read `run` (a folder with run.mcap, or the file). Raises ConfigError for a file that
    is not an urbansim log, and for a truncated one unless `allow_truncated`."""
    from mcap.exceptions import EndOfFile
    from mcap.stream_reader import StreamReader
    from mcap.records import Attachment, Channel, DataEnd, Footer, Message, Metadata, Schema
    from foxglove_schemas_protobuf.Event_pb2 import Event
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
    from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud

    from urbansim.city import City

    path = log_path(run)
    metadata: dict[str, dict[str, str]] = {}
    attachments: dict[str, bytes] = {}
    topics: dict[int, str] = {}
    poses: dict[int, np.ndarray] = {}
    states: list[dict[str, np.ndarray]] = []
    seen: list[dict[str, np.ndarray]] = []
    contacts: list[tuple[int, ContactEvent]] = []
    failures: list[tuple[int, FailureEvent]] = []
    rows: list[dict[str, Any]] = []
    complete = False
    tick_ns = None
    try:
        with open(path, "rb") as f:
            for record in StreamReader(f, validate_crcs=True).records:
                if isinstance(record, Message):
                    topic = topics.get(record.channel_id)
                    if tick_ns is None:
                        raise ConfigError("log", f"{str(path)!r} has messages before its urbansim.run metadata")
                    k = round(record.log_time / tick_ns)
                    if topic == "/tf":
                        msg = FrameTransforms.FromString(record.data)
                        order = {t.child_frame_id: j for j, t in enumerate(msg.transforms)}
                        arr = np.array([[t.translation.x, t.translation.y, t.translation.z,
                                         t.rotation.w, t.rotation.x, t.rotation.y, t.rotation.z]
                                        for t in msg.transforms])
                        poses[k] = arr[[order[f"drone{i}"] for i in range(len(arr))]]
                    elif topic == "/drones/state":
                        states.append(_cloud_columns(PointCloud.FromString(record.data), STATE_COLUMNS))
                    elif topic == "/coverage/seen_changes":
                        seen.append(_cloud_columns(PointCloud.FromString(record.data), ("tick", "index")))
                    elif topic == "/events":
                        _event(Event.FromString(record.data), k, contacts, failures)
                    elif topic == "/metrics":
                        rows.append(json.loads(record.data))
                elif isinstance(record, Channel):
                    topics[record.id] = record.topic
                elif isinstance(record, Metadata):
                    metadata[record.name] = dict(record.metadata)
                    if record.name == "urbansim.run":
                        if record.metadata.get("format") != FORMAT:
                            raise ConfigError("log", f"{str(path)!r} is not an {FORMAT} log "
                                                     f"(format {record.metadata.get('format')!r})")
                        tick_ns = float(record.metadata["tick"]) * 1e9
                elif isinstance(record, Attachment):
                    attachments[record.name] = record.data
                elif isinstance(record, (DataEnd, Footer)):
                    complete = True
                elif isinstance(record, Schema):
                    pass
    except ConfigError:
        raise
    except (EndOfFile, struct.error):
        # the file stops inside a record (its length field or its body): a killed run, readable up to its last whole chunk
        if "urbansim.run" not in metadata:
            raise ConfigError("log", f"{str(path)!r} is not a readable MCAP log (it ends before its "
                                     "run metadata)") from None
    except Exception as exc:  # noqa: BLE001 - any other decoding failure means the bytes are not a log
        raise ConfigError("log", f"{str(path)!r} is not a readable MCAP log ({_reason(exc)})") from None
    if "urbansim.run" not in metadata or "city.json" not in attachments or "points.npy" not in attachments:
        raise ConfigError("log", f"{str(path)!r} is not an urbansim run log (no run metadata, map or points)")
    run = metadata["urbansim.run"]
    n = int(run["n_agents"])
    columns = {c: np.concatenate([b[c] for b in states]) if states else np.zeros(0) for c in STATE_COLUMNS}
    # whole ticks only: every drone's record and the pose (a killed run can stop between them)
    counts = np.bincount(columns["tick"].astype(np.int64), minlength=1) if states else np.zeros(1, np.int64)
    ticks = np.array(sorted(k for k in np.flatnonzero(counts == n) if k in poses), dtype=np.int64)
    if not complete and not allow_truncated:
        last = int(ticks[-1]) if len(ticks) else 0
        raise ConfigError("log", f"{str(path)!r} is truncated after tick {last} (was the run killed? "
                                 "--partial reads it up to there)")
    keep = np.isin(columns["tick"], ticks)
    order = np.lexsort((columns["agent"][keep], columns["tick"][keep]))
    state = {c: v[keep][order].reshape(len(ticks), n) for c, v in columns.items()}
    pose = np.array([poses[int(k)] for k in ticks]).reshape(len(ticks), n, 7)
    changes_tick = np.concatenate([b["tick"] for b in seen]).astype(np.int64) if seen else np.zeros(0, np.int64)
    changes_index = np.concatenate([b["index"] for b in seen]).astype(np.int64) if seen else np.zeros(0, np.int64)
    last = int(ticks[-1]) if len(ticks) else 0
    within = changes_tick <= last  # a killed run's last chunk may hold changes past its last whole tick
    changes_tick, changes_index = changes_tick[within], changes_index[within]
    seen_ticks, starts = np.unique(changes_tick, return_index=True)
    city = City.from_json(attachments["city.json"].decode(), where="log city.json")
    points = np.load(io.BytesIO(attachments["points.npy"]), allow_pickle=False)
    log = RunLog(path=path, metadata=metadata, config=json.loads(run["config"]), log_config=json.loads(run["log"]),
                 city=city, points=points, start_positions=np.array(json.loads(run["start_positions"]), dtype=float),
                 ticks=ticks, positions=pose[..., :3], quaternions=pose[..., 3:],
                 targets=np.stack([state["target_x"], state["target_y"], state["target_z"]], axis=-1),
                 observing=state["observing"] > 0, failed=state["failed"] > 0, impulse=state["impulse"],
                 target_clips=state["target_clips"].astype(np.int64), seen_ticks=seen_ticks,
                 seen_changes=np.split(changes_index, starts[1:]) if len(starts) else [],
                 contacts=[c for c in contacts if c[0] <= last] if not complete else contacts,
                 failures=[f for f in failures if f[0] <= last] if not complete else failures,
                 metric_rows=rows, truncated=not complete, modes=state["mode"].astype(np.int64))
    return log


_NUMPY_TYPE = {1: "u1", 2: "i1", 3: "<u2", 4: "<i2", 5: "<u4", 6: "<i4", 7: "<f4", 8: "<f8"}
STATE_COLUMNS = ("tick", "agent", "observing", "failed", "impulse", "target_clips", "target_x", "target_y",
                 "target_z", "mode")


def _cloud_columns(cloud: Any, names: tuple[str, ...]) -> dict[str, np.ndarray]:
    """The named fields of a foxglove.PointCloud's packed points, by the layout the message declares."""
    fields = {f.name: (f.offset, _NUMPY_TYPE.get(f.type)) for f in cloud.fields}
    missing = [c for c in names if c not in fields or fields[c][1] is None]
    if missing or cloud.point_stride <= 0 or len(cloud.data) % cloud.point_stride:
        raise ConfigError("log", f"a point cloud lacks the fields {missing} or has a bad stride")
    dtype = np.dtype({"names": list(names), "formats": [fields[c][1] for c in names],
                      "offsets": [fields[c][0] for c in names], "itemsize": cloud.point_stride})
    record = np.frombuffer(cloud.data, dtype=dtype)
    return {c: record[c] for c in names}


def _event(event: Any, tick: int, contacts: list[tuple[int, ContactEvent]],
           failures: list[tuple[int, FailureEvent]]) -> None:
    meta = {kv.key: kv.value for kv in event.metadata}
    if meta.get("kind") == "contact":
        contacts.append((tick, ContactEvent(float(meta["time"]), int(meta["agent"]), meta["other"],
                                            int(meta["other_index"]))))
    elif meta.get("kind") == "failure":
        failures.append((tick, FailureEvent(int(meta["agent"]), float(meta["time"]), meta["reason"])))


def _reason(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def recompute_metrics(log: RunLog) -> dict[str, Any]:
    """The run's `metrics` block recomputed from the log alone (needs poses logged every tick)."""
    from dataclasses import asdict

    from eval.intruders import VisitRecorder
    from eval.intruders import evaluate as evaluate_intruders
    from eval.logs.writer import NO_MODE
    from eval.metrics import CoverageMetrics
    from eval.mission import MissionConfig
    from urbansim.spec import MissionSpec

    every = int(log.log_config.get("log_pose_every", 1))
    if every != 1:
        raise ConfigError("log", f"poses were logged every {every} ticks; recomputing the metrics needs every tick "
                                 "(--log-pose-every 1)")
    config = MissionConfig.from_dict(log.config)
    spec = MissionSpec(city=log.city, tick=config.tick, timestep=config.timestep, sensing=config.sensing(),
                       clearance=config.clearance)
    metrics = CoverageMetrics(log.points, spec, n_agents=log.n_agents, log_every=config.log_every,
                              start_positions=log.start_positions)
    contacts_at: dict[int, list[ContactEvent]] = {}
    for k, c in log.contacts:
        contacts_at.setdefault(k, []).append(c)
    failures_at: dict[int, list[FailureEvent]] = {}
    for k, f in log.failures:
        failures_at.setdefault(k, []).append(f)
    if not np.array_equal(log.ticks, np.arange(1, len(log.ticks) + 1)):
        raise ConfigError("log", f"{str(log.path)!r} misses pose samples; cannot recompute its metrics")
    visits = VisitRecorder(len(log.points)) if config.intruders else None
    for s, (k, seen) in enumerate(log.iter_seen()):
        mode = None if log.modes is None or (log.modes[s] == NO_MODE).all() else log.modes[s]
        metrics.update(k, k * config.tick, seen, positions=log.positions[s], observing=log.observing[s],
                       failed=log.failed[s], impulse=log.impulse[s], new_contacts=contacts_at.get(k, ()),
                       new_failures=failures_at.get(k, ()), mode=mode)
        if visits is not None:
            visits.update(k, seen)
    series = metrics.timeseries
    if not series or series[-1]["ticks"] != metrics.ticks:  # as the run's series, ending at the last tick
        series.append(metrics.row())
    out = metrics.final()
    out["failures"] = [asdict(f) for _, f in log.failures]
    report = json.loads(log.metadata["urbansim.run"].get("planner_report", "{}"))
    if report:
        out["planner_report"] = report
    out["target_clips"] = int(log.target_clips[-1].sum()) if len(log.target_clips) else 0
    if visits is not None:
        out["intruders"] = evaluate_intruders(visits.history(), log.points, config.tick, config.intruder_config(),
                                              log.city)
    return out

