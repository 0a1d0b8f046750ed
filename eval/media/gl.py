"""An offscreen OpenGL context for MuJoCo's renderer: EGL unless MUJOCO_GL says otherwise.

MuJoCo picks its context class when `mujoco` is first imported, which urbansim does long
before a render starts; so the context is made here from `mujoco.egl` (or `mujoco.osmesa`,
`mujoco.glfw`) directly. Where no display is present, MUJOCO_GL is set to egl so that
anything started from this process agrees.
"""

from __future__ import annotations

import os
from typing import Any

from urbansim.errors import ConfigError

BACKENDS = ("egl", "osmesa", "glfw")


def backend() -> str:
    """The context kind to use: MUJOCO_GL when it names one, else egl (set when no display is present)."""
    chosen = os.environ.get("MUJOCO_GL", "").strip().lower()
    if chosen in BACKENDS:
        return chosen
    if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        os.environ["MUJOCO_GL"] = "egl"
    return "egl"


def open_context(width: int, height: int) -> Any:
    """A current GL context of at least `width` x `height`; ConfigError naming the fix when none opens."""
    kind = backend()
    try:
        if kind == "egl":
            from mujoco.egl import GLContext
        elif kind == "osmesa":
            from mujoco.osmesa import GLContext
        else:
            from mujoco.glfw import GLContext
        context = GLContext(width, height)
        context.make_current()
    except Exception as exc:  # noqa: BLE001 - any failure to open a context has the same remedy
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ConfigError("render", f"cannot open an offscreen OpenGL context through {kind.upper()} ({reason}); "
                                    "install Mesa's EGL (Debian: apt-get install libegl1 libegl-mesa0 "
                                    "libgl1-mesa-dri libgles2), or set MUJOCO_GL=osmesa to use the slower OSMesa "
                                    "fallback (Debian: libosmesa6)") from None
    return context
