"""urbansim: a MuJoCo testbed for quadrotor swarms doing multi-agent coverage of cities."""

import os as _os

# Headless by default: render offscreen through EGL unless a display exists or the user
# chose a backend. Nothing in urbansim opens a window unless asked.
if "MUJOCO_GL" not in _os.environ and not _os.environ.get("DISPLAY"):
    _os.environ["MUJOCO_GL"] = "egl"
if "PYOPENGL_PLATFORM" not in _os.environ and _os.environ.get("MUJOCO_GL") == "egl":
    _os.environ["PYOPENGL_PLATFORM"] = "egl"

__version__ = "0.1.0"
