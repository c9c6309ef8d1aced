"""What the render tests share: a machine without GL, made by pointing EGL at no vendor library."""

import os
import subprocess
import sys

import pytest


def no_gl_env(tmp_path) -> dict[str, str]:
    """The environment of a process in which EGL opens no display. Made with an empty glvnd vendor
    list; where libEGL is not glvnd's, that list is not read and EGL still opens: MuJoCo's own
    GLContext, not our code, decides, so a refusal that stopped working is never skipped over."""
    env = {**os.environ, "MUJOCO_GL": "egl", "__EGL_VENDOR_LIBRARY_FILENAMES": str(tmp_path / "none.json")}
    probe = "import mujoco; mujoco.GLContext(64, 64).make_current()"
    if subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True).returncode == 0:
        pytest.skip("cannot take GL away here: this libEGL ignores __EGL_VENDOR_LIBRARY_FILENAMES (not glvnd)")
    return env
