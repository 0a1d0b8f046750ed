"""`render_video`: a logged run to an MP4, encoded by imageio-ffmpeg's bundled ffmpeg.

The video is written to a hidden file beside `out` and renamed into place when complete,
so a failed or interrupted render leaves no partial video.
"""

from __future__ import annotations

import os
import signal
import sys
import tempfile
from pathlib import Path
from typing import Any, Callable

import numpy as np

from eval.media.render import RenderConfig, Replay, frame_count
from urbansim.errors import ConfigError

# imageio-ffmpeg's quality scale (0..10) and x264's speed preset, per render quality
VIDEO_QUALITY = {"fast": 6.0, "paper": 9.0}
X264_PRESET = {"fast": "ultrafast", "paper": "medium"}


def frame_ticks(last_tick: int, tick: float, fps: float, speed: float) -> np.ndarray:
    """The tick each frame shows: frame j is simulated time j * speed / fps, rounded to a tick."""
    count = frame_count(last_tick * tick, fps, speed)
    times = np.arange(count) * speed / fps
    return np.minimum(np.rint(times / tick).astype(np.int64), last_tick)


def check_output(out: str | Path, suffix: str = ".mp4") -> Path:
    """`out` as a file path whose folder takes files (made when writing); ConfigError otherwise.
    Creates nothing, so a command refused later leaves no folder behind."""
    from eval.outputs import check_file

    path = Path(out)
    if path.suffix.lower() != suffix:
        raise ConfigError("--out", f"must end in {suffix}, got {str(path)!r}")
    return check_file(path, "--out")


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def render_video(log: Any, out: str | Path, config: RenderConfig = RenderConfig(),
                 progress: Callable[[int, int], None] | None = None) -> int:
    """Render every frame of `log` (an `eval.logs.reader.RunLog`) into the MP4 `out`; returns the frame count.

    `progress(done, total)` is called after each frame."""
    import imageio_ffmpeg

    config = config.validate()
    path = check_output(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    ticks = frame_ticks(log.last_tick, log.tick, config.fps, config.speed)
    replay = Replay(log, config)
    fd, tmp_name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}-", suffix=".mp4")
    os.close(fd)
    tmp = Path(tmp_name)
    writer = None
    try:
        writer = imageio_ffmpeg.write_frames(str(tmp), (config.width, config.height), fps=config.fps,
                                             quality=VIDEO_QUALITY[config.quality], macro_block_size=2,
                                             ffmpeg_log_level="error",
                                             output_params=["-preset", X264_PRESET[config.quality]])
        writer.send(None)  # start ffmpeg
        for j, k in enumerate(ticks):
            frame = np.ascontiguousarray(replay.frame(int(k)))
            # a stop (SIGINT, SIGTERM) waits for the frame on its way to ffmpeg: cut inside
            # it, ffmpeg reads a short frame and prints a decoder error beside our one line
            held = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
            try:
                writer.send(frame)
            finally:
                signal.pthread_sigmask(signal.SIG_SETMASK, held)
            if progress is not None:
                progress(j + 1, len(ticks))
        writer.close()
        writer = None
        tmp.replace(path)
    finally:
        if writer is not None:
            writer.close()
        replay.close()
        tmp.unlink(missing_ok=True)
    return len(ticks)


def progress_bar(stream: Any = sys.stderr) -> Callable[[int, int], None]:
    """A tqdm bar over frames, opened on the first frame."""
    from tqdm import tqdm

    state: dict[str, Any] = {}

    def update(done: int, total: int) -> None:
        bar = state.get("bar")
        if bar is None:
            bar = state["bar"] = tqdm(total=total, unit="frame", file=stream, dynamic_ncols=True, mininterval=0.5)
        bar.update(done - bar.n)
        if done == total:
            bar.close()

    def close() -> None:   # a stopped render ends its bar's line before the one-line message
        if state.get("bar") is not None:
            state["bar"].close()

    update.close = close  # type: ignore[attr-defined]
    return update
