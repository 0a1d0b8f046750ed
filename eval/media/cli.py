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


def cmd_render(args: argparse.Namespace) -> int:
    from eval.logs.reader import read_log
    from eval.media.render import RenderConfig
    from eval.media.video import check_output, progress_bar, render_video

    config = RenderConfig(**{name: getattr(args, name) for name in args.render_fields}).validate()
    check_output(args.out)
    log = read_log(args.run, allow_truncated=args.partial)
    frames = render_video(log, args.out, config, progress=None if args.quiet else progress_bar())
    print(f"wrote {args.out}: {frames} frames, {config.width}x{config.height} at {config.fps:g} fps "
          f"({config.speed:g}x)")
    return 0
