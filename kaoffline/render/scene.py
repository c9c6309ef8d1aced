"""The simulator side of a rendered episode: an offscreen env with the camera set, and the
replay of recorded actions from the state at reset, a picture per state.

Pictures come from the env's own `rgb_array` render (gymnasium's MujocoRenderer, OpenGL through
MUJOCO_GL: egl by default, osmesa where no EGL device opens). Rendering reads the simulator and
moves only the goal marker (gymnasium-robotics' `_render_callback`), so the replay is the
recorded episode bit for bit (tests/render checks it).
"""

from __future__ import annotations

import contextlib
import gc
import os
import sys
import warnings

import numpy as np

from kaoffline.data.schema import DataError
from kaoffline.envs.fetch import FetchEnv

# The camera looks down at the table from the side (the robot on the left, +x to the right), so
# a push or slide runs across the picture with the goal in view: FetchSlide's table is 1.25 m
# long (goals up to x = 1.7 m, the puck may slide to its end); the others share one 0.5 m table.
CAMERAS = {
    "FetchSlide-v4": {"distance": 1.675, "azimuth": 90.0, "elevation": -60.0, "lookat": (1.27, 0.75, 0.4)},
    "default": {"distance": 1.3, "azimuth": 90.0, "elevation": -60.0, "lookat": (1.3, 0.75, 0.42)},
}


class RenderError(DataError):
    """Rendering refused: no OpenGL backend, an episode that cannot be rendered, a bad setting."""


def gl_hint(error: BaseException | str) -> str:
    """The one line for a machine where no GL backend opens: MUJOCO_GL, what failed, the packages."""
    backend = os.environ.get("MUJOCO_GL", "egl")
    why = str(error).splitlines()[0] if str(error) else type(error).__name__
    return (
        f"no OpenGL backend opens offscreen (MUJOCO_GL={backend}: {why}); install EGL (apt install libegl1 "
        "libegl-mesa0, MUJOCO_GL=egl) or OSMesa (apt install libosmesa6, MUJOCO_GL=osmesa)"
    )


@contextlib.contextmanager
def _quiet_gl():
    """A failed GL start leaves half-built contexts whose __del__ raises, and glfw warns: keep
    the one-line error alone on the terminal."""
    hook = sys.unraisablehook
    sys.unraisablehook = lambda *_: None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        gc.collect()
        sys.unraisablehook = hook


def open_render_env(env_id: str, zone: str = "all", size: int = 480) -> FetchEnv:
    """A FetchEnv rendering `size` x `size` RGB pictures from CAMERAS' view; RenderError (one
    line naming MUJOCO_GL and the packages) when no GL backend opens. It renders one picture
    here, so a machine without GL is refused before any work starts."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    failure, picture = None, None
    with _quiet_gl():  # the error is raised after it: the failed context's traceback collected first
        try:
            env = FetchEnv(env_id, zone=zone, render_mode="rgb_array")  # mujoco's import opens the GL library
            renderer = env.sim.mujoco_renderer
            cam = CAMERAS.get(env_id, CAMERAS["default"])
            renderer.default_cam_config = {**cam, "lookat": np.array(cam["lookat"])}
            renderer.width = renderer.height = size
            vis = env.model.vis.global_
            vis.offwidth, vis.offheight = max(vis.offwidth, size), max(vis.offheight, size)
            env.reset(seed=0)
            picture = env.render()
        except Exception as e:  # noqa: BLE001 - whatever the backend raises (ImportError, mujoco.FatalError, ...)
            failure = gl_hint(e)
    if failure:
        raise RenderError(failure)
    if picture is None or picture.shape != (size, size, 3):
        raise RenderError(
            gl_hint(f"a picture of shape {getattr(picture, 'shape', None)}, expected ({size}, {size}, 3)")
        )
    return env


def close_render_env(env: FetchEnv) -> None:
    with _quiet_gl():
        env.close()


def picture(env: FetchEnv) -> np.ndarray:
    """The picture of `env`'s state now, (size, size, 3) uint8 (its GL context made current first:
    another env's may have been since)."""
    env.sim.mujoco_renderer.viewer.make_context_current()
    return env.render()


def replay_pictures(env: FetchEnv, initial_state: np.ndarray, actions: np.ndarray):
    """Restore `initial_state` and step `actions` (T, 4) as recorded (float32): yields
    (t, picture of state t, observation of state t) for t = 0..T."""
    env.sim.mujoco_renderer.viewer.make_context_current()  # another env's context may have been made current since
    o = env.set_sim_state(initial_state)
    yield 0, env.render(), o
    for t, a in enumerate(np.asarray(actions, dtype=np.float32)):
        o = env.step(a)[0]
        yield t + 1, env.render(), o
