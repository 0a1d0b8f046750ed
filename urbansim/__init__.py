"""urbansim: a MuJoCo testbed for quadrotor swarms doing multi-agent coverage of cities."""

import os as _os

# Headless by default: render offscreen through EGL unless a display exists or the user
# chose a backend. Nothing in urbansim opens a window unless asked.
if "MUJOCO_GL" not in _os.environ and not _os.environ.get("DISPLAY"):
    _os.environ["MUJOCO_GL"] = "egl"
if "PYOPENGL_PLATFORM" not in _os.environ and _os.environ.get("MUJOCO_GL") == "egl":
    _os.environ["PYOPENGL_PLATFORM"] = "egl"


def _numba_cache_dir() -> None:
    """Compiled kernels are cached beside the sources when that folder is writable; for a
    user who does not own the installation they go to a cache folder of the user's own
    (numba finds no cache locator otherwise and fails at import)."""
    if "NUMBA_CACHE_DIR" in _os.environ or _os.access(_os.path.dirname(__file__), _os.W_OK):
        return
    base = _os.environ.get("XDG_CACHE_HOME") or _os.path.join(_os.path.expanduser("~"), ".cache")
    target = _os.path.join(base, "urbansim", "numba")
    try:
        _os.makedirs(target, exist_ok=True)
    except OSError:
        import tempfile

        target = _os.path.join(tempfile.gettempdir(), f"urbansim-numba-{_os.getuid()}")
        _os.makedirs(target, exist_ok=True)
    _os.environ["NUMBA_CACHE_DIR"] = target


_numba_cache_dir()

__version__ = "0.1.0"
