"""MuJoCo Fetch environments with a lean step path, goal zones and contact ground truth.

    from kaoffline.envs import make_env
    env = make_env("FetchSlide-v4", zone="far")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    info["is_success"], info["contact"]

    import gymnasium, kaoffline.envs                    # registers kaoffline/Fetch*-v4
    env = gymnasium.make("kaoffline/FetchSlideFar-v4")  # the same env behind gymnasium's wrappers

`FetchEnv` is a `gymnasium.Env` with the goal-env interface of gymnasium-robotics (Dict
observation of observation/achieved_goal/desired_goal, `compute_reward(achieved, desired, info)`
on batches). It wraps the gymnasium-robotics env (model, reset and goal sampling stay theirs, so
the same seed gives the same episode) and replaces `step`: gymnasium-robotics builds observations
through name lookups and generic helpers on every call, which costs a large share of a step
(docs/benchmarks.md).
The replacement does the same arithmetic on precomputed indices; `tests/envs` checks it equals
gymnasium-robotics to the bit.

Episodes end by truncation only (Fetch never terminates). `make_env` counts the 50 steps inside
the env, with no wrappers on the step path; `gymnasium.make` builds it without that count and
applies gymnasium's own `TimeLimit(50)` instead, so the limit is applied once either way and
`gymnasium.make(..., max_episode_steps=N)` works as for any registered env.
"""

from __future__ import annotations

import math
import os
import warnings

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from kaoffline.envs.zones import ZONES, goal_in_zone
from kaoffline.errors import KaError

FETCH_ENV_IDS = ("FetchReach-v4", "FetchPush-v4", "FetchPickAndPlace-v4", "FetchSlide-v4")
ZONED_ENV_IDS = ("FetchSlide-v4",)
# gymnasium ids registered on import of kaoffline.envs: (gymnasium-robotics env, goal zone)
GYMNASIUM_IDS = {
    "kaoffline/FetchReach-v4": ("FetchReach-v4", "all"),
    "kaoffline/FetchPush-v4": ("FetchPush-v4", "all"),
    "kaoffline/FetchPickAndPlace-v4": ("FetchPickAndPlace-v4", "all"),
    "kaoffline/FetchSlide-v4": ("FetchSlide-v4", "all"),
    "kaoffline/FetchSlideNear-v4": ("FetchSlide-v4", "near"),
    "kaoffline/FetchSlideFar-v4": ("FetchSlide-v4", "far"),
}
EPISODE_LENGTH = 50
N_SUBSTEPS = 20
GRIPPER_BODIES = ("robot0:gripper_link", "robot0:r_gripper_finger_link", "robot0:l_gripper_finger_link")
# Farther than the gripper travels in one step (measured <= 0.033 m per axis at full action) plus
# the object's own displacement: the substep contact scan is skipped when no gripper geom's
# bounding sphere can reach the object's within the step.
GRIPPER_TRAVEL_M = 0.08


class EnvError(KaError, ValueError):
    """A bad environment request (unknown id, zone on an env without zones)."""


def check_env_zone(env_id: str, zone: str, error: type[Exception] = EnvError) -> None:
    """`--env` is a Fetch task and `--zone` one of its goal zones (only FetchSlide has near/far):
    the one check, for the env itself and every command."""
    if env_id not in FETCH_ENV_IDS:
        raise error(f"--env {env_id}: unknown env id, expected one of {', '.join(FETCH_ENV_IDS)}")
    if zone not in ZONES:
        raise error(f"--zone {zone}: expected one of {', '.join(ZONES)}")
    if zone != "all" and env_id not in ZONED_ENV_IDS:
        raise error(f"--zone {zone}: {env_id} has no goal zones (only {', '.join(ZONED_ENV_IDS)})")


def compute_reward(achieved_goal, desired_goal, threshold: float = 0.05) -> np.ndarray:
    """Sparse Fetch reward on batches: 0 where ||achieved - desired|| <= threshold, else -1.

    Equals gymnasium-robotics' `compute_reward` (reward_type="sparse"), float32.
    """
    d = np.linalg.norm(np.asarray(achieved_goal) - np.asarray(desired_goal), axis=-1)
    return -(d > threshold).astype(np.float32)


def compute_success(achieved_goal, desired_goal, threshold: float = 0.05) -> np.ndarray:
    """gymnasium-robotics' `_is_success`: strict `d < threshold` (reward uses `d > threshold`)."""
    d = np.linalg.norm(np.asarray(achieved_goal) - np.asarray(desired_goal), axis=-1)
    return d < threshold


def register_fetch_envs() -> None:
    """Import gymnasium-robotics (which registers the Fetch envs), keeping its notices quiet."""
    import contextlib
    import io

    # gymnasium-robotics prints a notice about the Adroit envs to stderr on import; not ours to show
    with warnings.catch_warnings(), contextlib.redirect_stderr(io.StringIO()):
        warnings.simplefilter("ignore")
        import gymnasium_robotics

        gym.register_envs(gymnasium_robotics)


def register_gymnasium_ids() -> None:
    """Register GYMNASIUM_IDS with gymnasium (once; a second import does not re-register)."""
    for gym_id, (env_id, zone) in GYMNASIUM_IDS.items():
        if gym_id not in gym.registry:
            gym.register(
                gym_id,
                entry_point="kaoffline.envs.fetch:FetchEnv",
                max_episode_steps=EPISODE_LENGTH,
                kwargs={"env_id": env_id, "zone": zone, "max_episode_steps": None},
            )


def _gym_env(env_id: str, render_mode: str | None = None):
    register_fetch_envs()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return gym.make(env_id, render_mode=render_mode)


_EPS4 = np.finfo(np.float64).eps * 4.0


def _mat2euler(m) -> tuple[float, float, float]:
    """gymnasium_robotics.utils.rotations.mat2euler for one row-major 3x3 matrix, on scalars.

    numpy's arctan2 is kept (not math.atan2): the two differ in the last bit for some inputs.
    """
    cy = np.sqrt(m[8] * m[8] + m[5] * m[5])
    if cy > _EPS4:
        return -np.arctan2(m[5], m[8]), -np.arctan2(-m[2], cy), -np.arctan2(m[1], m[0])
    return 0.0, -np.arctan2(-m[2], cy), -np.arctan2(-m[3], m[4])


class FetchEnv(gym.Env):
    """One Fetch env: gymnasium-robotics' model and reset, a lean step, zones, contact truth.

    `max_episode_steps`: `truncated` is True from that step on (None: never, for a TimeLimit
    wrapper to decide). `render_mode`: None or "rgb_array" (gymnasium-robotics' renderer).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}

    def __init__(
        self,
        env_id: str,
        zone: str = "all",
        seed: int | None = None,
        max_episode_steps: int | None = EPISODE_LENGTH,
        render_mode: str | None = None,
    ):
        check_env_zone(env_id, zone)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise EnvError(
                f"render_mode {render_mode!r}: expected None or one of {', '.join(self.metadata['render_modes'])}"
            )
        if max_episode_steps is not None and max_episode_steps < 1:
            raise EnvError(f"max_episode_steps {max_episode_steps}: expected None or a positive step count")
        os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering, whichever way the env is built
        import mujoco

        self.env_id, self.zone = env_id, zone
        self.max_episode_steps, self.render_mode = max_episode_steps, render_mode
        self._mj = mujoco
        self.gym_env = _gym_env(env_id, render_mode)
        self.sim = self.gym_env.unwrapped
        m = self.model = self.sim.model
        self.data = self.sim.data
        self.has_object = bool(self.sim.has_object)
        self.distance_threshold = float(self.sim.distance_threshold)
        self.dt = N_SUBSTEPS * m.opt.timestep
        self.obs_dim = 25 if self.has_object else 10
        # the spaces of gymnasium-robotics' env, own objects (seeding ours leaves theirs alone)
        box = lambda n: spaces.Box(-np.inf, np.inf, shape=(n,), dtype="float64")  # noqa: E731
        self.observation_space = spaces.Dict(
            dict(desired_goal=box(3), achieved_goal=box(3), observation=box(self.obs_dim))
        )
        self.action_space = spaces.Box(-1.0, 1.0, shape=(4,), dtype="float32")

        name2id = mujoco.mj_name2id
        self._grip_site = name2id(m, mujoco.mjtObj.mjOBJ_SITE, "robot0:grip")
        weld = int(np.flatnonzero(m.eq_type == mujoco.mjtEq.mjEQ_WELD)[0])
        a, b = int(m.eq_obj1id[weld]), int(m.eq_obj2id[weld])
        self._mocap_id, self._welded_body = (
            (m.body_mocapid[a], b) if m.body_mocapid[a] != -1 else (m.body_mocapid[b], a)
        )
        fingers = [
            name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j)
            for j in ("robot0:r_gripper_finger_joint", "robot0:l_gripper_finger_joint")
        ]
        self._finger_qpos = np.array([m.jnt_qposadr[j] for j in fingers])
        self._finger_qvel = np.array([m.jnt_dofadr[j] for j in fingers])
        self._act_qposadr = np.array([m.jnt_qposadr[m.actuator_trnid[i, 0]] for i in range(m.nu)], dtype=int)
        self._act_bias = np.array([m.actuator_biastype[i] != 0 for i in range(m.nu)], dtype=bool)
        self._jacp = np.zeros((3, m.nv))
        self._jacp_obj = np.zeros((3, m.nv))
        self._jacr_obj = np.zeros((3, m.nv))
        if self.has_object:
            self._obj_site = name2id(m, mujoco.mjtObj.mjOBJ_SITE, "object0")
            grip_bodies = [name2id(m, mujoco.mjtObj.mjOBJ_BODY, n) for n in GRIPPER_BODIES]
            obj_body = name2id(m, mujoco.mjtObj.mjOBJ_BODY, "object0")
            grip_geoms = np.flatnonzero(np.isin(m.geom_bodyid, grip_bodies))
            obj_geoms = np.flatnonzero(m.geom_bodyid == obj_body)
            self._touch_table = np.zeros((m.ngeom, m.ngeom), dtype=bool)
            self._touch_table[np.ix_(grip_geoms, obj_geoms)] = True
            self._touch_table[np.ix_(obj_geoms, grip_geoms)] = True
            self._grip_geoms, self._obj_geom = grip_geoms, int(obj_geoms[0])
            self._gate_radii = m.geom_rbound[grip_geoms] + m.geom_rbound[obj_geoms].max() + GRIPPER_TRAVEL_M
        self.goal = np.zeros(3)
        self.initial_gripper_xpos = np.asarray(self.sim.initial_gripper_xpos).copy()
        self._obj_velp = np.zeros(3)  # object-vs-gripper velocity * dt of the last observation (contact gate)
        self._elapsed = 0
        self.exact_contact = False  # True: scan every substep, no distance gate (tests compare the two)
        self.track_contact = True  # False: no contact scan at all (`contact` is always False); faster steps
        if seed is not None:
            self.reset(seed=seed)

    # -- the random generator: gymnasium-robotics' ----------------------------------------------
    # Initial states and goals are drawn by the wrapped env's generator, so `np_random` (and the
    # `_np_random` that gymnasium's checks read) is that generator, seeded by `reset(seed=...)`.
    @property
    def _np_random(self):
        return self.sim._np_random

    @_np_random.setter
    def _np_random(self, value) -> None:
        self.sim._np_random = value

    @property
    def _np_random_seed(self):
        return self.sim._np_random_seed

    @_np_random_seed.setter
    def _np_random_seed(self, value) -> None:
        self.sim._np_random_seed = value

    # -- reset ------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict[str, np.ndarray], dict]:
        """gymnasium-robotics' reset; in a zone, goals are redrawn from the env's RNG until inside.
        `options` is accepted and unused (as in gymnasium-robotics)."""
        self.sim.reset(seed=seed)
        goal = self.sim.goal
        while not goal_in_zone(goal, self.zone):
            goal = self.sim._sample_goal().copy()
        self.sim.goal = self.goal = goal
        self._elapsed = 0
        return self._observe(), {}

    # -- step -------------------------------------------------------------------------------
    def step(self, action) -> tuple[dict[str, np.ndarray], float, bool, bool, dict]:
        """Apply `action` (4,), run 20 substeps; (obs, reward, terminated, truncated, info) with
        info = {"is_success": bool, "contact": bool (gripper-object contact in any substep)}."""
        m, d, mj = self.model, self.data, self._mj
        action = np.clip(action, -1.0, 1.0)
        if action.shape != (4,):
            raise EnvError(f"action of shape {action.shape}: expected (4,)")
        self._set_action(action)
        contact = False
        if self.has_object and self.track_contact and (self.exact_contact or self._contact_possible()):
            for _ in range(N_SUBSTEPS):
                mj.mj_step(m, d)
                contact = contact or self._gripper_touches_object()
        else:
            mj.mj_step(m, d, nstep=N_SUBSTEPS)
        self._end_step()
        obs = self._observe()
        dist = float(np.linalg.norm(obs["achieved_goal"] - self.goal))  # the same expression as gymnasium-robotics
        self._elapsed += 1
        truncated = self.max_episode_steps is not None and self._elapsed >= self.max_episode_steps
        return (
            obs,
            0.0 if dist <= self.distance_threshold else -1.0,
            False,
            truncated,
            {"is_success": dist < self.distance_threshold, "contact": contact},
        )

    def advance(self, action: np.ndarray) -> None:
        """`step`'s physics alone, for rollouts that read the state themselves (continuations in
        `kaoffline.annotate.continuations`): no observation, no contact scan, no step count. `action` must be
        a clipped (4,) array; `step` with the same action leaves the simulator in the same state."""
        self._set_action(action)
        self._mj.mj_step(self.model, self.data, nstep=N_SUBSTEPS)
        self._end_step()

    def _set_action(self, action: np.ndarray) -> None:
        m, d = self.model, self.data
        pos_delta = action[:3] * 0.05
        if m.nu:
            gripper = action[3] if not self.sim.block_gripper else 0.0
            d.ctrl[:] = np.where(self._act_bias, d.qpos[self._act_qposadr] + gripper, gripper)
        d.mocap_pos[self._mocap_id] = d.xpos[self._welded_body] + pos_delta
        d.mocap_quat[self._mocap_id] = d.xquat[self._welded_body] + (1.0, 0.0, 1.0, 0.0)

    def _end_step(self) -> None:
        if self.sim.block_gripper:
            self.data.qpos[self._finger_qpos] = 0.0
            self._mj.mj_forward(self.model, self.data)

    # -- the simulator state ----------------------------------------------------------------
    # What restores an episode exactly: MuJoCo's integration state (mj_getState, mjSTATE_INTEGRATION:
    # time, qpos, qvel, act, qacc_warmstart, ctrl, eq_active, mocap, userdata, plugin state) less
    # the applied forces, then the goal in float64. Fetch never applies forces: gymnasium-robotics'
    # reset zeroes them (mj_resetData) and nothing writes them, so `set_sim_state` restores them as
    # that reset does. The goal is not MuJoCo state, and the dataset's desired_goal is float32
    # while success is decided on the float64 goal.
    @property
    def sim_state_spec(self) -> int:
        st = self._mj.mjtState
        return int(st.mjSTATE_INTEGRATION) & ~int(st.mjSTATE_QFRC_APPLIED | st.mjSTATE_XFRC_APPLIED)

    @property
    def sim_state_dim(self) -> int:
        return self._mj.mj_stateSize(self.model, self.sim_state_spec) + 3

    def sim_state_names(self) -> list[str]:
        """The name of each value of `get_sim_state()`, in order (MuJoCo's order of mjtState bits)."""
        m = self.model
        sizes = [
            ("time", 1),
            ("qpos", m.nq),
            ("qvel", m.nv),
            ("act", m.na),
            ("qacc_warmstart", m.nv),
            ("ctrl", m.nu),
            ("eq_active", m.neq),
            ("mocap_pos", 3 * m.nmocap),
            ("mocap_quat", 4 * m.nmocap),
            ("userdata", m.nuserdata),
            ("plugin_state", m.npluginstate),
        ]
        names = [name if n == 1 and name == "time" else f"{name}.{i}" for name, n in sizes for i in range(n)]
        return names + ["goal.x", "goal.y", "goal.z"]

    def get_sim_state(self) -> np.ndarray:
        """The state (float64, `sim_state_dim`) that `set_sim_state` restores this env to."""
        n = self.sim_state_dim - 3
        out = np.empty(n + 3)
        self._mj.mj_getState(self.model, self.data, out[:n], self.sim_state_spec)
        out[n:] = self.goal
        return out

    @property
    def restores_mid_episode(self) -> bool:
        """Whether `set_sim_state` restores a state taken after a step exactly. Block-gripper envs
        (Reach, Push, Slide) end each step in mj_forward, so the kinematics the next step reads
        follow from the state; PickAndPlace's hold those of the last substep's start, which the
        state does not carry (the state at reset is restored exactly in every env)."""
        return bool(self.sim.block_gripper)

    def set_sim_state(self, state, elapsed: int = 0) -> dict[str, np.ndarray]:
        """Restore a `get_sim_state()` state (taken at reset, or after step `elapsed` of a block-
        gripper env) as gymnasium-robotics' reset builds one: mj_resetData, the state, mj_forward
        (which leaves the state, qacc_warmstart included, as it is). Returns the observation."""
        m, d, mj = self.model, self.data, self._mj
        state = np.asarray(state, dtype=np.float64)
        if state.shape != (self.sim_state_dim,):
            raise EnvError(
                f"simulator state of shape {state.shape}: expected ({self.sim_state_dim},) for {self.env_id}"
            )
        if elapsed and not self.restores_mid_episode:
            raise EnvError(
                f"{self.env_id}: a state after step {elapsed} is not restorable exactly "
                "(its step does not end in mj_forward); restore the state at reset and replay"
            )
        mj.mj_resetData(m, d)
        mj.mj_setState(m, d, state[:-3], self.sim_state_spec)
        self.sim.goal = self.goal = state[-3:].copy()
        mj.mj_forward(m, d)
        self._elapsed = elapsed
        return self._observe()

    # -- the goal-env interface (gymnasium-robotics' GoalEnv), as HER relabelling calls it -----------
    def compute_reward(self, achieved_goal, desired_goal, info) -> np.ndarray:
        """Sparse reward on (..., 3) batches, float32; `info` is unused."""
        return compute_reward(achieved_goal, desired_goal, self.distance_threshold)

    def compute_terminated(self, achieved_goal, desired_goal, info) -> bool:
        return False  # Fetch tasks continue at the goal (as in gymnasium-robotics)

    def compute_truncated(self, achieved_goal, desired_goal, info) -> bool:
        return False  # a time limit, not a function of the goals (as in gymnasium-robotics)

    def render(self):
        """An RGB frame (render_mode="rgb_array"); None without a render mode."""
        return None if self.render_mode is None else self.sim.render()

    def _contact_possible(self) -> bool:
        v = self._obj_velp
        rel_disp = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
        gaps = self.data.geom_xpos[self._grip_geoms] - self.data.geom_xpos[self._obj_geom]
        return bool((np.einsum("ij,ij->i", gaps, gaps) < (self._gate_radii + 2.0 * rel_disp) ** 2).any())

    def _gripper_touches_object(self) -> bool:
        c = self.data.contact
        return bool(self._touch_table[c.geom1, c.geom2].any())

    def _observe(self) -> dict[str, np.ndarray]:
        m, d, mj, dt = self.model, self.data, self._mj, self.dt
        grip_pos = d.site_xpos[self._grip_site].copy()
        mj.mj_jacSite(m, d, self._jacp, None, self._grip_site)
        grip_velp = (self._jacp @ d.qvel) * dt
        gripper_state = d.qpos[self._finger_qpos]
        gripper_vel = d.qvel[self._finger_qvel] * dt
        if not self.has_object:
            obs = np.concatenate([grip_pos, gripper_state, grip_velp, gripper_vel])
            return {"observation": obs, "achieved_goal": grip_pos.copy(), "desired_goal": self.goal.copy()}
        object_pos = d.site_xpos[self._obj_site].copy()
        object_rot = _mat2euler(d.site_xmat[self._obj_site])
        mj.mj_jacSite(m, d, self._jacp_obj, self._jacr_obj, self._obj_site)
        object_velp = self._obj_velp = (self._jacp_obj @ d.qvel) * dt - grip_velp
        object_velr = (self._jacr_obj @ d.qvel) * dt
        obs = np.concatenate(
            [
                grip_pos,
                object_pos,
                object_pos - grip_pos,
                gripper_state,
                object_rot,
                object_velp,
                object_velr,
                grip_velp,
                gripper_vel,
            ]
        )
        return {"observation": obs, "achieved_goal": object_pos, "desired_goal": self.goal.copy()}

    # -- helpers ----------------------------------------------------------------------------
    def gripper_pos(self) -> np.ndarray:
        return self.data.site_xpos[self._grip_site].copy()

    def close(self) -> None:
        self.gym_env.close()


def make_env(env_id: str, zone: str = "all", seed: int | None = None) -> FetchEnv:
    """A Fetch env (FetchReach/Push/PickAndPlace/Slide-v4) with goals restricted to `zone`,
    truncating at step 50, unwrapped (the pipeline's fast path)."""
    return FetchEnv(env_id, zone=zone, seed=seed)


def contact_bounds(contact: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(E, T) contact flags -> (any contact, first contact step, last contact step), each (E,)."""
    return contact.any(axis=1), np.argmax(contact, axis=1), contact.shape[1] - 1 - np.argmax(contact[:, ::-1], axis=1)
