"""Flight logs: DIR/run.mcap in Foxglove's schemas, read back to the run's exact metrics."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from eval.logs import LOG_FILE, LogConfig
from eval.logs.reader import read_log, recompute_metrics
from eval.logs.writer import RECORD_BATCH
from eval.mission import MissionConfig, run_mission
from urbansim.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
CONFIG = MissionConfig(planner="ergodic", agents=3, steps=80, points=800, city="tall-sparse", seed=2)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("logged")
    # small chunks, so the file holds many and a cut file has whole ones to read
    run_mission(CONFIG, out, log=LogConfig(log_chunk_kib=16, log_grid_every=5))
    return out


def _records(path: Path):
    from mcap.reader import make_reader
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        return summary, list(reader.iter_messages())


def test_every_channel_uses_a_foxglove_schema_and_every_message_decodes_against_it(run_dir):
    """Decoded with classes built from the schema records alone, as Foxglove does."""
    import foxglove_schemas_protobuf
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    published = {name[:-len("_pb2.py")] for name in os.listdir(os.path.dirname(foxglove_schemas_protobuf.__file__))
                 if name.endswith("_pb2.py")}
    summary, messages = _records(run_dir / LOG_FILE)
    classes = {}
    for sid, schema in summary.schemas.items():
        if schema.encoding == "jsonschema":
            assert schema.name == "urbansim.Metrics"
            classes[sid] = json.loads(schema.data)
            continue
        assert schema.encoding == "protobuf"
        package, _, message = schema.name.partition(".")
        assert package == "foxglove" and message in published, schema.name
        pool = descriptor_pool.DescriptorPool()
        files = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
        for fd in files.file:
            pool.Add(fd)
        classes[sid] = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
    topics = {c.topic for c in summary.channels.values()}
    assert {"/city", "/tf", "/drones", "/drones/state", "/coverage/seen_changes", "/coverage/grid", "/metrics",
            "/events", "/log"} <= topics
    counts: dict[str, int] = {}
    for schema, channel, message in messages:
        cls = classes[schema.id]
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
        if isinstance(cls, dict):
            row = json.loads(message.data)
            assert set(row) == set(cls["properties"])
            assert all(v is None or isinstance(v, (int, float)) for v in row.values())
        else:
            decoded = cls.FromString(message.data)
            # nothing the schema does not know: re-encoded and decoded again, it is the same message
            assert cls.FromString(decoded.SerializeToString()) == decoded
            assert len(decoded.SerializeToString()) <= len(message.data)
    assert counts["/tf"] == CONFIG.steps and counts["/drones/state"] == CONFIG.steps // RECORD_BATCH
    assert counts["/coverage/grid"] == CONFIG.steps // 5
    assert counts["/drones"] == 2 + CONFIG.steps // 10  # the bodies, the first tick, then every 10 ticks
    assert counts["/city"] == 1 and counts["/metrics"] == CONFIG.steps // 10


def test_fast_pose_encoding_decodes_to_the_message_the_protobuf_classes_build():
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms

    from eval.logs.wire import FrameTransformsEncoder

    rng = np.random.default_rng(3)
    names = [f"drone{i}" for i in range(12)]
    positions = rng.normal(size=(12, 3)) * 50
    positions[0] = 0.0  # proto3 leaves zeros out; explicit ones must decode the same
    quats = rng.normal(size=(12, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    for t_ns in (0, 5, 1_000_000_000, 123_456_789_012):
        data = FrameTransformsEncoder("world", names).encode(t_ns, positions, quats)
        reference = FrameTransforms()
        for i, name in enumerate(names):
            tf = reference.transforms.add(parent_frame_id="world", child_frame_id=name)
            tf.timestamp.seconds, tf.timestamp.nanos = divmod(t_ns, 1_000_000_000)
            tf.translation.x, tf.translation.y, tf.translation.z = positions[i]
            tf.rotation.w, tf.rotation.x, tf.rotation.y, tf.rotation.z = quats[i]
        assert FrameTransforms.FromString(data) == reference


def test_city_scene_has_one_box_per_building_at_its_footprint(run_dir):
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    _, messages = _records(run_dir / LOG_FILE)
    city = read_log(run_dir).city
    scene = SceneUpdate.FromString(next(m.data for _, c, m in messages if c.topic == "/city"))
    cubes = scene.entities[0].cubes[1:]  # the first is the ground
    assert len(cubes) == len(city.buildings)
    for cube, b in zip(cubes, city.buildings):
        x0, y0, x1, y1 = b.bounds
        assert cube.pose.position.x - cube.size.x / 2 == pytest.approx(x0)
        assert cube.pose.position.y + cube.size.y / 2 == pytest.approx(y1)
        assert cube.size.z == pytest.approx(b.height)


def test_metrics_recomputed_from_the_log_equal_metrics_json(run_dir):
    written = json.loads((run_dir / "metrics.json").read_text())["metrics"]
    assert recompute_metrics(read_log(run_dir)) == written
    assert written["coverage_percent"] > 0  # a run that saw something, so the equality means something


def test_log_rebuilds_poses_targets_and_observing(run_dir):
    log = read_log(run_dir)
    n = CONFIG.agents
    assert log.positions.shape == (CONFIG.steps, n, 3) and log.targets.shape == (CONFIG.steps, n, 3)
    assert np.allclose(np.linalg.norm(log.quaternions, axis=2), 1.0)
    # the drones fly, so the log is not a constant; consecutive poses are a physical step apart
    step = np.linalg.norm(np.diff(log.positions, axis=0), axis=2)
    assert step.max() < 20.0 * CONFIG.tick and step.sum() > 1.0
    written = json.loads((run_dir / "metrics.json").read_text())["metrics"]
    assert np.allclose(log.observing.sum(axis=0).sum() * CONFIG.tick / n, written["time_observing_mean"])
    # a point's seen flag is only ever true while some observing drone is within a footprint of it
    radius = float(log.metadata["urbansim.run"]["footprint_radius"])
    for s, (k, seen) in enumerate(log.iter_seen()):
        if seen.any():
            obs = log.positions[s][log.observing[s], :2]
            d = np.linalg.norm(log.points[seen][:, None, :] - obs[None], axis=2).min(axis=1)
            assert d.max() <= radius * 1.6


def test_log_streams_while_flying(tmp_path):
    """The file grows during the mission (chunks are written as they fill), not at the end;
    it streams into the run's staging folder, which becomes the run folder at the end."""
    sizes = []
    out = tmp_path / "run"
    staging = tmp_path / ".run.writing"

    class Watch:
        def on_tick(self, state) -> None:
            if state.ticks % 20 == 0:
                sizes.append((staging / LOG_FILE).stat().st_size)

    run_mission(CONFIG, out, observers=[Watch()], log=LogConfig(log_chunk_kib=16))
    assert (out / LOG_FILE).stat().st_size >= sizes[-1] and not staging.exists()
    assert len(sizes) >= 3 and sizes[-1] > sizes[0] > 0


def test_truncated_log_reads_to_its_last_whole_chunk(run_dir, tmp_path):
    from mcap.reader import make_reader

    data = (run_dir / LOG_FILE).read_bytes()
    with open(run_dir / LOG_FILE, "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 4
    full = read_log(run_dir)
    tick_ns = CONFIG.tick * 1e9
    for chunk in (chunks[1], chunks[len(chunks) // 2]):
        cut = chunk.chunk_start_offset + chunk.chunk_length + 7  # a few bytes into the next record
        path = tmp_path / f"cut{cut}.mcap"
        path.write_bytes(data[:cut])
        with pytest.raises(ConfigError, match="truncated"):
            read_log(path)
        log = read_log(path, allow_truncated=True)
        assert log.truncated
        # the whole chunks end at this tick; records go out every RECORD_BATCH ticks, so at most
        # one batch before it is not whole yet
        last_in_chunk = round(chunk.message_end_time / tick_ns)
        assert last_in_chunk - RECORD_BATCH <= log.last_tick <= last_in_chunk
        assert log.last_tick > 0
        s = log.last_tick
        assert np.array_equal(log.positions, full.positions[:s])
        assert np.array_equal(log.observing, full.observing[:s])


def test_pose_rate_flag_thins_the_log_and_refuses_to_recompute(tmp_path):
    config = MissionConfig(planner="rectangular", agents=2, steps=30, points=300, city="tall-sparse")
    run_mission(config, tmp_path, log=LogConfig(log_pose_every=10))
    log = read_log(tmp_path)
    assert log.ticks.tolist() == [1, 10, 20, 30]
    with pytest.raises(ConfigError, match="every 10 ticks"):
        recompute_metrics(log)


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "eval.cli", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=300)


def test_cli_no_log_and_bad_logs_exit_2_with_one_line(run_dir, tmp_path):
    out = tmp_path / "nolog"
    r = _cli("run", "--steps", "3", "--agents", "1", "--points", "50", "--planner", "rectangular",
             "--out", str(out), "--quiet", "--no-log")
    assert r.returncode == 0, r.stderr
    assert (out / "metrics.json").is_file() and not (out / LOG_FILE).exists()
    corrupt = tmp_path / "corrupt"
    corrupt.mkdir()
    (corrupt / LOG_FILE).write_bytes(np.random.default_rng(0).bytes(5000))
    cut = tmp_path / "cut"
    cut.mkdir()
    (cut / LOG_FILE).write_bytes((run_dir / LOG_FILE).read_bytes()[:20000])
    for bad, word in ((out, "no run.mcap"), (corrupt, "not a readable MCAP"), (cut, "truncated"),
                      (tmp_path / "missing", "neither")):
        r = _cli("log", str(bad))
        assert r.returncode == 2, (bad, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1 and word in r.stderr, r.stderr
    ok = _cli("log", str(run_dir))
    assert ok.returncode == 0 and "equal" in ok.stdout, ok.stdout + ok.stderr
    partial = _cli("log", str(cut), "--partial")
    assert partial.returncode == 0 and "truncated" in partial.stdout, partial.stderr


def test_a_sweep_run_asked_for_its_log_keeps_it(tmp_path):
    from eval.experiments.sweep import execute_run

    config = MissionConfig(planner="rectangular", agents=2, steps=20, points=200, city="tall-sparse")
    outcome = execute_run(config.to_dict(), {"run_id": "r1"}, str(tmp_path / "r1"), flight_log=True)
    assert outcome["status"] == "done", outcome
    written = json.loads((tmp_path / "r1" / "metrics.json").read_text())["metrics"]
    assert recompute_metrics(read_log(tmp_path / "r1")) == written


def test_contacts_and_failures_go_out_as_events_and_come_back(tmp_path):
    import dataclasses

    from eval.logs import MissionLog
    from eval.mission import build_mission
    from urbansim.protocols import ContactEvent, FailureEvent

    mission = build_mission(MissionConfig(planner="rectangular", agents=2, steps=5, points=100, city="tall-sparse"))
    log = MissionLog(tmp_path / LOG_FILE, LogConfig())
    sim = mission.simulation
    sim.reset()
    log.start(mission)
    events = {2: ([ContactEvent(0.152, 1, "building", 7)], []),
              4: ([ContactEvent(0.36, 0, "agent", 1), ContactEvent(0.4, 1, "ground", -1)],
                  [FailureEvent(1, 0.4, "left the world")])}
    for _ in range(5):
        state = sim.step()
        contacts, failures = events.get(state.ticks, ([], []))
        log.on_tick(dataclasses.replace(state, new_contacts=contacts, new_failures=failures))
    log.close()
    back = read_log(tmp_path)
    assert back.contacts == [(k, c) for k, (cs, _) in sorted(events.items()) for c in cs]
    assert back.failures == [(4, FailureEvent(1, 0.4, "left the world"))]


def test_view_serves_the_log_channels_live_to_foxglove_on_loopback():
    """A Foxglove WebSocket client is advertised every channel and receives decodable poses."""
    pytest.importorskip("foxglove")
    websockets = pytest.importorskip("websockets")
    import asyncio
    import re
    import struct

    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms

    proc = subprocess.Popen([sys.executable, "-m", "eval.cli", "view", "--foxglove", "--port", "0", "--steps",
                             "600", "--agents", "2", "--points", "200", "--city", "tall-sparse", "--planner",
                             "rectangular"], cwd=ROOT, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)

    async def client(port: int) -> tuple[dict, FrameTransforms]:
        async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1",
                                                                               "foxglove.websocket.v1"]) as ws:
            channels: dict = {}
            while "/tf" not in channels:
                msg = await asyncio.wait_for(ws.recv(), 30)
                if isinstance(msg, str) and json.loads(msg).get("op") == "advertise":
                    channels.update({c["topic"]: c for c in json.loads(msg)["channels"]})
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId":
                                                                             channels["/tf"]["id"]}]}))
            while True:
                msg = await asyncio.wait_for(ws.recv(), 30)
                if isinstance(msg, bytes) and msg[0] == 1:  # message data: op, subscription, log time, payload
                    assert struct.unpack_from("<I", msg, 1)[0] == 7
                    return channels, FrameTransforms.FromString(msg[13:])

    try:
        line = proc.stderr.readline()
        while line and "serving" not in line:
            line = proc.stderr.readline()
        match = re.search(r"ws://127\.0\.0\.1:(\d+)", line)
        assert match, line
        channels, poses = asyncio.run(client(int(match.group(1))))
    finally:
        proc.kill()
        proc.wait(timeout=30)
    assert {t: c["schemaName"] for t, c in channels.items()} == {
        "/city": "foxglove.SceneUpdate", "/tf": "foxglove.FrameTransforms", "/drones": "foxglove.SceneUpdate",
        "/drones/state": "foxglove.PointCloud", "/coverage/seen_changes": "foxglove.PointCloud",
        "/coverage/grid": "foxglove.Grid", "/metrics": "urbansim.Metrics", "/events": "foxglove.Event",
        "/log": "foxglove.Log"}
    assert [t.child_frame_id for t in poses.transforms] == ["drone0", "drone1"]
    assert all(t.translation.z > 0 for t in poses.transforms)
