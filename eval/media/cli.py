"""`urbansim render`: added to the command line by `add_parsers`."""

from __future__ import annotations

import argparse
from typing import Callable


def add_parsers(sub: argparse._SubParsersAction, formatter: Callable[[str], argparse.HelpFormatter],
                add_config_flags: Callable[..., list[str]]) -> None:
    """`add_config_flags` is eval.cli's flag generator (passed in: eval.cli imports this module)."""
    from eval.media.render import RenderConfig

    p = sub.add_parser("render", formatter_class=formatter, help="render a logged run to an MP4 video",
                       description="Replay RUN_DIR/run.mcap through MuJoCo's offscreen renderer (EGL; "
                                   "MUJOCO_GL=osmesa for the OSMesa fallback) and encode the frames with "
                                   "imageio-ffmpeg's ffmpeg: paths flown (red where not observing), footprints, "
                                   "per-drone regions for voronoi and rectangular, the points seen so far and a "
                                   "caption. A run of T s gives floor(T fps / speed) + 1 frames.")
    p.add_argument("run", metavar="RUN_DIR", help="a run folder holding run.mcap (or the .mcap file)")
    p.add_argument("--out", required=True, metavar="FILE.mp4", help="the video to write (replaced when complete)")
    p.add_argument("--partial", action="store_true", help="render a truncated log (a killed run) up to its end")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    names = add_config_flags(p, RenderConfig, extra_help={"camera": "top or chase", "quality": "fast or paper"})
    p.set_defaults(func=cmd_render, render_fields=names)

    from eval.media.figure import FigureConfig

    q = sub.add_parser("figure", formatter_class=formatter, help="fly the six planners and draw the paper's Fig. 1",
                       description="Fly (or replay, when DIR/runs/PLANNER holds the same run) every planner in "
                                   "one city with one trial seed, and write DIR/fig1.png and DIR/fig1.pdf: three "
                                   "top-down panels per planner (start, middle, end) rendered through MuJoCo "
                                   "from the flight logs, with DIR/PLANNER.mp4 beside them.")
    q.add_argument("--out", required=True, metavar="DIR", help="output folder (created if missing)")
    q.add_argument("--quiet", action="store_true", help="no progress lines")
    names = add_config_flags(q, FigureConfig)
    q.set_defaults(func=cmd_figure, figure_fields=names)

    from eval.mission import MissionConfig

    v = sub.add_parser("view", formatter_class=formatter, help="fly a mission in MuJoCo's passive viewer",
                       description="Fly a mission (the same flags as `urbansim run`) in MuJoCo's passive "
                                   "viewer; the loop stays urbansim's. Needs a display.")
    fields_ = add_config_flags(v, MissionConfig, skip=("planner_options",))
    v.add_argument("--pace", choices=("realtime", "fast"), default="realtime",
                   help="realtime: one simulated second per second; fast: as fast as the machine flies")
    v.add_argument("--foxglove", action="store_true",
                   help="serve the flight log's channels live to Foxglove (ws://HOST:PORT) instead of a window")
    v.add_argument("--host", default="127.0.0.1", help="--foxglove: the address to listen on (loopback by default)")
    v.add_argument("--port", type=int, default=8765, help="--foxglove: the port (0: any free one)")
    v.set_defaults(func=cmd_view, config_fields=fields_)


def cmd_render(args: argparse.Namespace) -> int:
    from eval.logs.reader import read_log
    from eval.media.render import RenderConfig
    from eval.media.video import check_output, progress_bar, render_video

    config = RenderConfig(**{name: getattr(args, name) for name in args.render_fields}).validate()
    check_output(args.out)
    log = read_log(args.run, allow_truncated=args.partial)
    progress = None if args.quiet else progress_bar()
    try:
        frames = render_video(log, args.out, config, progress=progress)
    finally:
        if progress is not None:
            progress.close()  # type: ignore[attr-defined]
    print(f"wrote {args.out}: {frames} frames, {config.width}x{config.height} at {config.fps:g} fps "
          f"({config.speed:g}x)")
    return 0


def cmd_figure(args: argparse.Namespace) -> int:
    import sys

    from eval.media.figure import FigureConfig, make_figure

    from eval.outputs import check_folder

    config = FigureConfig(**{name: getattr(args, name) for name in args.figure_fields}).validate()
    check_folder(args.out, "--out")
    progress = None if args.quiet else (lambda text: print(f"urbansim figure: {text}", file=sys.stderr))
    result = make_figure(config, args.out, progress=progress)
    print(f"wrote {result['png']} and {result['pdf']} ({len(result['panels'])} panels)")
    return 0


def cmd_view(args: argparse.Namespace) -> int:
    import os
    import time

    from eval.mission import MissionConfig, build_mission
    from urbansim.errors import ConfigError

    config = MissionConfig(**{name: getattr(args, name) for name in args.config_fields}).validate()
    if not args.foxglove:  # the server's flags would be silently ignored without it
        for flag, value, default in (("--host", args.host, "127.0.0.1"), ("--port", args.port, 8765)):
            if value != default:
                raise ConfigError(flag, f"is used only with --foxglove (the live server), got {value!r} without it; "
                                        "add --foxglove or drop it")
    if args.foxglove:
        return _serve(config, args)
    if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        raise ConfigError("view", "no display here (DISPLAY is not set): fly it with `urbansim run` and watch "
                                  "it with `urbansim render RUN_DIR --out FILE.mp4`, or open DIR/run.mcap in "
                                  "Foxglove, or serve it live with --foxglove")
    import mujoco.viewer

    mission = build_mission(config)
    sim = mission.simulation
    sim.reset()
    world = mission.world
    with mujoco.viewer.launch_passive(world.model, world.data) as viewer:
        start = time.perf_counter()
        while viewer.is_running() and sim.ticks < config.steps:
            sim.step()
            viewer.sync()
            if args.pace == "realtime":
                ahead = sim.time - (time.perf_counter() - start)
                if ahead > 0:
                    time.sleep(ahead)
    # the viewer's thread tears its window down after the block; exiting under it crashes GLFW
    time.sleep(1.0)
    print(f"flew {sim.ticks} ticks ({sim.time:g} s)")
    return 0


def _serve(config, args: argparse.Namespace) -> int:
    import sys
    import time

    from eval.logs import LogConfig, MissionLog
    from eval.logs.live import FoxgloveSink
    from eval.mission import build_mission

    sink = FoxgloveSink(args.host, args.port)
    log = MissionLog(None, LogConfig(), sink=sink)
    try:
        mission = build_mission(config, [log])
        sim = mission.simulation
        sim.reset()
        log.start(mission)
        print(f"urbansim view: serving on ws://{args.host}:{sink.port} (open it in Foxglove)", file=sys.stderr,
              flush=True)
        start = time.perf_counter()
        while sim.ticks < config.steps:
            sim.step()
            if args.pace == "realtime":
                ahead = sim.time - (time.perf_counter() - start)
                if ahead > 0:
                    time.sleep(ahead)
        log.close()
    finally:
        sink.stop()
    return 0
