"""Rendering logged runs headless through EGL: pixels checked against the geometry they show."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import shapely
from matplotlib.path import Path as PolyPath

from eval.logs import LogConfig
from eval.logs.reader import read_log
from eval.mission import MissionConfig, run_mission
from urbansim.citygen import PRESETS

ROOT = Path(__file__).resolve().parents[1]
BARE = dict(footprints=False, trails=False, caption=False, points=False, regions=False)


def _egl_available() -> bool:
    probe = subprocess.run([sys.executable, "-c", "from eval.media.gl import open_context; open_context(16, 16)"],
                           cwd=ROOT, capture_output=True, text=True, timeout=120,
                           env={**os.environ, "MUJOCO_GL": "egl"})
    return probe.returncode == 0


pytestmark = pytest.mark.skipif(not _egl_available(), reason="no EGL: ./dev installs Mesa's EGL (Debian, as root)")


def _fly(out: Path, **fields) -> Path:
    run_mission(MissionConfig(**fields), out, log=LogConfig())
    return out


@pytest.fixture(scope="module")
def flown(tmp_path_factory) -> Path:
    """Voronoi drones climb over roofs (not observing) and observe in the streets: both kinds of path."""
    return _fly(tmp_path_factory.mktemp("voronoi"), planner="voronoi", agents=3, steps=150, points=600,
                city="tall-sparse", seed=1)


def _otsu(values: np.ndarray) -> float:
    """The threshold that best splits `values` into two classes (Otsu's method on 256 bins)."""
    hist, edges = np.histogram(values, bins=256)
    centres = (edges[:-1] + edges[1:]) / 2
    w0 = np.cumsum(hist)
    w1 = w0[-1] - w0
    m0 = np.cumsum(hist * centres) / np.maximum(w0, 1)
    m1 = ((hist * centres).sum() - np.cumsum(hist * centres)) / np.maximum(w1, 1)
    return float(centres[np.argmax(w0 * w1 * (m0 - m1) ** 2)])


@pytest.mark.parametrize("preset", PRESETS.names())
def test_rendered_roofs_match_the_projected_footprints(preset, tmp_path):
    from eval.media.render import RenderConfig, Replay

    log = read_log(_fly(tmp_path, planner="rectangular", agents=2, steps=2, points=100, city=preset))
    replay = Replay(log, RenderConfig(width=640, height=360, **BARE))
    try:
        image = replay.frame(0).astype(float)
    finally:
        replay.close()
    # the map's pixels, from the projection of its corners
    l1, l2 = log.city.extent
    (c0, r1), (c1, r0) = replay.project(np.array([[0.0, 0.0], [l1, l2]]))
    rows, cols = np.mgrid[0:image.shape[0], 0:image.shape[1]]
    in_map = (cols > c0 + 1) & (cols < c1 - 1) & (rows > r0 + 1) & (rows < r1 - 1)
    lum = image.mean(axis=2)
    rendered = in_map & (lum > _otsu(lum[in_map]))
    expected = np.zeros_like(in_map)
    centres = np.column_stack([cols.ravel(), rows.ravel()])
    for b in log.city.buildings:
        polygon = PolyPath(replay.project(np.asarray(b.footprint, dtype=float)))
        expected |= polygon.contains_points(centres).reshape(in_map.shape)
    expected &= in_map
    iou = (rendered & expected).sum() / (rendered | expected).sum()
    assert expected.sum() > 500 and iou >= 0.9, f"{preset}: IoU {iou:.3f}"


def _segments(log, observing: bool, replay) -> shapely.MultiLineString:
    """The logged path pieces of one observing state, in pixels: sample s-1 to s has tick s's flag."""
    lines = []
    for i in range(log.n_agents):
        path = np.vstack([log.start_positions[i][None], log.positions[:, i]])[:, :2]
        px = replay.project(path)
        for s in np.flatnonzero(log.observing[:, i] == observing):
            lines.append(px[s:s + 2])
    return shapely.MultiLineString(lines)


def test_trails_are_drawn_red_exactly_where_the_log_says_not_observing(flown):
    from eval.media.render import RenderConfig, Replay

    log = read_log(flown)
    assert log.observing.any() and (~log.observing).any()  # the run has both, or the test means nothing
    replay = Replay(log, RenderConfig(width=960, height=540, **{**BARE, "trails": True}))
    try:
        image = replay.frame(log.last_tick)
        bare = Replay(log, RenderConfig(width=960, height=540, **BARE))
        try:
            background = bare.frame(log.last_tick).copy()
        finally:
            bare.close()
    finally:
        replay.close()
    red = (image[..., 0] > 200) & (image[..., 1] < 60) & (image[..., 2] < 60)
    drawn = np.abs(image.astype(int) - background.astype(int)).sum(axis=2) > 30
    rows, cols = np.nonzero(red)
    not_observing = _segments(log, False, replay)
    observing = _segments(log, True, replay)
    near_not = shapely.buffer(not_observing, 4.0)  # the line's width and the 0.15 m simplification
    # every red pixel lies on a stretch the log marks not observing
    assert red.sum() > 50
    assert shapely.contains_xy(near_not, cols, rows).mean() >= 0.99
    # and the stretches flown observing, away from the others, hold trail pixels but no red
    only_observing = shapely.difference(shapely.buffer(observing, 1.5), shapely.buffer(not_observing, 6.0))
    rows_all, cols_all = np.mgrid[0:image.shape[0], 0:image.shape[1]]
    inside = shapely.contains_xy(only_observing, cols_all, rows_all)
    assert inside.sum() > 50
    assert not red[inside].any()
    assert drawn[inside].mean() > 0.3  # the coloured trail is there


def test_points_seen_so_far_are_drawn_on_the_ground(flown):
    from eval.media.render import SEEN_RGB, RenderConfig, Replay

    log = read_log(flown)
    replay = Replay(log, RenderConfig(width=960, height=540, **{**BARE, "points": True}))
    try:
        image = replay.frame(log.last_tick).astype(float) / 255
        ever = log.seen_so_far(log.last_tick)
    finally:
        replay.close()
    px = np.rint(replay.project(log.points)).astype(int)
    colour = image[px[:, 1], px[:, 0]]
    dot = np.abs(colour - SEEN_RGB).max(axis=1) < 0.35
    assert ever.sum() > 20 and (~ever).sum() > 20
    # a seen point is drawn where it is (unless a roof covers it: points are on the ground)
    assert dot[ever].mean() > 0.8
    assert dot[~ever].mean() < 0.2


def test_video_decodes_to_the_expected_frame_count_and_size(flown, tmp_path):
    import imageio_ffmpeg

    from eval.media.render import RenderConfig, frame_count
    from eval.media.video import render_video

    log = read_log(flown)
    out = tmp_path / "v.mp4"
    config = RenderConfig(width=320, height=180, fps=10.0, speed=5.0)
    n = render_video(log, out, config)
    duration = log.last_tick * log.tick  # 15 s: frames at 0, 0.5, ..., 15 s
    assert n == frame_count(duration, 10.0, 5.0) == 31
    reader = imageio_ffmpeg.read_frames(str(out))
    meta = next(reader)
    frames = [np.frombuffer(f, dtype=np.uint8) for f in reader]
    assert tuple(meta["size"]) == (320, 180)
    assert len(frames) == n and all(f.size == 320 * 180 * 3 for f in frames)
    # the run moves: the first and last frames differ
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).mean() > 1.0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["v.mp4"]


def _cli(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "eval.cli", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=300, env={**os.environ, **(env or {})})


def test_render_bad_input_is_one_line_and_exit_2(flown, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    blocker = tmp_path / "file"
    blocker.write_text("x")
    out = str(tmp_path / "v.mp4")
    cases = [
        (["render", str(empty), "--out", out], "run.mcap"),
        (["render", str(flown), "--out", out, "--camera", "side"], "camera"),
        (["render", str(flown), "--out", out, "--width", "0"], "width"),
        (["render", str(flown), "--out", str(blocker / "v.mp4")], "out"),
        (["render", str(flown), "--out", out, "--camera", "chase", "--drone", "9"], "drone"),
    ]
    for args, word in cases:
        r = _cli(*args)
        assert r.returncode == 2, (args, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1 and word in r.stderr, r.stderr
    assert not list(tmp_path.glob("*.mp4")) and not list(tmp_path.glob(".v-*"))


def test_a_context_that_cannot_open_names_the_osmesa_fallback(flown, tmp_path):
    import ctypes.util

    if ctypes.util.find_library("OSMesa"):
        pytest.skip("OSMesa is installed here, so it opens")
    r = _cli("render", str(flown), "--out", str(tmp_path / "v.mp4"), env={"MUJOCO_GL": "osmesa"})
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "OSMesa" in r.stderr and "EGL" in r.stderr
    assert not (tmp_path / "v.mp4").exists()


def test_chase_view_renders_the_followed_drone(flown, tmp_path):
    from eval.media.render import RenderConfig
    from eval.media.video import render_video

    log = read_log(flown)
    out = tmp_path / "chase.mp4"
    # 15 s at 2 frames a video second and 10x: frames at 0, 5, 10 and 15 s
    assert render_video(log, out, RenderConfig(camera="chase", drone=1, width=160, height=90, fps=2.0,
                                               speed=10.0)) == 4
    assert out.stat().st_size > 0


def test_figure_has_18_panels_from_real_runs_and_replays_them(tmp_path):
    from eval.logs.reader import recompute_metrics
    from eval.media.figure import FigureConfig, make_figure
    from planners import planner_names

    config = FigureConfig(city="tall-sparse", agents=2, steps=20, points=200, panel_width=96, panel_height=64,
                          videos=False)
    result = make_figure(config, tmp_path)
    panels = result["panels"]
    assert len(panels) == 18
    assert [p["planner"] for p in panels[::3]] == planner_names() and len(set(planner_names())) == 6
    assert all([p["tick"] for p in panels[3 * r:3 * r + 3]] == [1, 10, 20] for r in range(6))
    for p in panels[::3]:
        run = Path(p["run"])
        written = __import__("json").loads((run / "metrics.json").read_text())
        assert written["config"]["planner"] == p["planner"]
        assert recompute_metrics(read_log(run)) == written["metrics"]  # a real, logged run
    from PIL import Image

    with Image.open(result["png"]) as png:
        assert png.size[0] > 3 * 96 and png.size[1] > 6 * 64
    assert Path(result["pdf"]).read_bytes()[:4] == b"%PDF"
    stamps = {p["run"]: (Path(p["run"]) / "metrics.json").stat().st_mtime_ns for p in panels}
    make_figure(config, tmp_path)  # a second figure replays the logged runs instead of flying them
    assert stamps == {p["run"]: (Path(p["run"]) / "metrics.json").stat().st_mtime_ns for p in panels}


def test_view_without_a_display_says_so_and_exits_2():
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    r = subprocess.run([sys.executable, "-m", "eval.cli", "view", "--steps", "5", "--agents", "1"], cwd=ROOT,
                       capture_output=True, text=True, timeout=300, env=env)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "no display" in r.stderr


def test_view_flies_the_mission_in_the_passive_viewer_where_a_display_exists():
    import shutil

    if not shutil.which("xvfb-run"):
        pytest.skip("no xvfb-run to give the viewer a display")
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    r = subprocess.run(["xvfb-run", "-a", "-s", "-screen 0 1280x720x24", sys.executable, "-m", "eval.cli", "view",
                        "--steps", "30", "--agents", "2", "--points", "200", "--city", "tall-sparse", "--planner",
                        "rectangular", "--pace", "fast"], cwd=ROOT, capture_output=True, text=True, timeout=300,
                       env=env)
    assert r.returncode == 0, r.stderr
    assert "flew 30 ticks" in r.stdout
