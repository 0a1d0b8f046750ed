"""Render speed in the fast setting: one 1280x720 frame with every overlay, and a 60 s video.

Flies a 25-drone `voronoi` mission (per-drone regions recomputed every frame: the dearest
overlay) of 600 ticks (60 s), then times, in one run, (1) a frame at the last tick (every
trail at its longest) with all overlays, beside the same frame bare, and (2) `render_video`
of the whole run at 1x and 30 fps: 1801 frames rendered and encoded. Wall clock; on this
CPU-only machine MuJoCo draws through Mesa's llvmpipe.

    .venv/bin/python benchmarks/bench_render.py [--agents 25] [--steps 600] [--planner voronoi]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

FRAME_BUDGET = 0.040   # s, one 1280x720 frame with every overlay
VIDEO_BUDGET = 120.0   # s, a 60 s video at 30 fps


def main() -> None:
    from eval.logs import LogConfig
    from eval.logs.reader import read_log
    from eval.media.render import RenderConfig, Replay
    from eval.media.video import render_video
    from eval.mission import MissionConfig, run_mission

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, default=25)
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--planner", default="voronoi")
    parser.add_argument("--city", default="tall-dense")
    parser.add_argument("--no-video", action="store_true", help="time the frames only")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        run_mission(MissionConfig(planner=args.planner, agents=args.agents, steps=args.steps, city=args.city),
                    run, log=LogConfig())
        log = read_log(run)
        print(f"{args.agents} drones, {args.planner}, {args.city}, {log.last_tick} ticks; 1280x720, fast")
        for label, overlays in (("bare", False), ("every overlay", True)):
            flags = {} if overlays else dict(trails=False, footprints=False, regions=False, points=False,
                                             caption=False)
            replay = Replay(log, RenderConfig(**flags))
            try:
                replay.frame(log.last_tick)
                start = time.perf_counter()
                for _ in range(10):
                    replay.frame(log.last_tick)
                frame = (time.perf_counter() - start) / 10
            finally:
                replay.close()
            verdict = "" if not overlays else \
                f" (budget {1e3 * FRAME_BUDGET:.0f} ms): {'ok' if frame <= FRAME_BUDGET else 'OVER'}"
            print(f"frame, {label}: {1e3 * frame:.1f} ms{verdict}")
        if not args.no_video:
            config = RenderConfig(fps=30.0, speed=log.last_tick * log.tick / 60.0)
            start = time.perf_counter()
            frames = render_video(log, Path(tmp) / "v.mp4", config)
            took = time.perf_counter() - start
            size = (Path(tmp) / "v.mp4").stat().st_size
            print(f"60 s video at 30 fps: {frames} frames rendered and encoded in {took:.1f} s "
                  f"({1e3 * took / frames:.1f} ms a frame, {size / 1e6:.1f} MB) (budget {VIDEO_BUDGET:.0f} s): "
                  f"{'ok' if took <= VIDEO_BUDGET else 'OVER'}")


if __name__ == "__main__":
    main()
