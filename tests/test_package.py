"""The package as installed: headless by default, console command present."""

import os
import shutil
import subprocess
import sys


def test_headless_import_selects_egl_and_opens_no_window():
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "MUJOCO_GL", "PYOPENGL_PLATFORM")}
    code = "import os, urbansim, eval.cli, planners, controllers; print(os.environ['MUJOCO_GL'])"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "egl"


def test_user_choice_of_backend_is_kept():
    env = {**os.environ, "MUJOCO_GL": "osmesa"}
    out = subprocess.run([sys.executable, "-c", "import os, urbansim; print(os.environ['MUJOCO_GL'])"],
                         env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "osmesa"


def test_console_command_is_installed():
    exe = shutil.which("urbansim", path=os.path.dirname(sys.executable))
    assert exe is not None
    out = subprocess.run([exe, "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "city" in out.stdout and "run" in out.stdout
