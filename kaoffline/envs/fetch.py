"""MuJoCo Fetch environments with a lean step path, goal zones and contact ground truth.

    from kaoffline.envs import make_env
    env = make_env("FetchSlide-v4", zone="far", seed=0)
    obs = env.reset(seed=0)
    step = env.step(env.action_space_sample())   # FetchStep(obs, reward, success, contact)

`FetchEnv` wraps the gymnasium-robotics env (model, reset and goal sampling stay theirs, so the
same seed gives the same episode) and replaces `step`: gymnasium-robotics builds observations
through name lookups and generic helpers on every call, which costs about as much as the physics.
The replacement does the same arithmetic on precomputed indices; `tests/envs` checks it equals
gymnasium-robotics to the bit.
"""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass

import numpy as np

from kaoffline.envs.zones import ZONES, goal_in_zone

FETCH_ENV_IDS = ("FetchReach-v4", "FetchPush-v4", "FetchPickAndPlace-v4", "FetchSlide-v4")
ZONED_ENV_IDS = ("FetchSlide-v4",)
EPISODE_LENGTH = 50
N_SUBSTEPS = 20
GRIPPER_BODIES = ("robot0:gripper_link", "robot0:r_gripper_finger_link", "robot0:l_gripper_finger_link")
# Farther than the gripper travels in one step (measured <= 0.033 m per axis at full action) plus
# the object's own displacement: the substep contact scan is skipped when no gripper geom's
# bounding sphere can reach the object's within the step.
GRIPPER_TRAVEL_M = 0.08


class EnvError(ValueError):
    """A bad environment request (unknown id, zone on an env without zones)."""


@dataclass(frozen=True)
class FetchStep:
    obs: dict[str, np.ndarray]
    reward: float
    success: bool
    contact: bool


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

    import gymnasium as gym

    # gymnasium-robotics prints a notice about the Adroit envs to stderr on import; not ours to show
    with warnings.catch_warnings(), contextlib.redirect_stderr(io.StringIO()):
        warnings.simplefilter("ignore")
        import gymnasium_robotics

        gym.register_envs(gymnasium_robotics)


def _gym_env(env_id: str):
    import gymnasium as gym

    register_fetch_envs()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return gym.make(env_id)


_EPS4 = np.finfo(np.float64).eps * 4.0


def _mat2euler(m) -> tuple[float, float, float]:
    """gymnasium_robotics.utils.rotations.mat2euler for one row-major 3x3 matrix, on scalars.

    numpy's arctan2 is kept (not math.atan2): the two differ in the last bit for ~1 in 6 inputs.
    """
    cy = np.sqrt(m[8] * m[8] + m[5] * m[5])
    if cy > _EPS4:
        return -np.arctan2(m[5], m[8]), -np.arctan2(-m[2], cy), -np.arctan2(m[1], m[0])
    return 0.0, -np.arctan2(-m[2], cy), -np.arctan2(-m[3], m[4])


class FetchEnv:
    """One Fetch env: gymnasium-robotics' model and reset, a lean step, zones, contact truth."""

    def __init__(self, env_id: str, zone: str = "all", seed: int | None = None):
        if env_id not in FETCH_ENV_IDS:
            raise EnvError(f"unknown env id {env_id!r}: expected one of {', '.join(FETCH_ENV_IDS)}")
        if zone not in ZONES:
            raise EnvError(f"unknown zone {zone!r}: expected one of {', '.join(ZONES)}")
        if zone != "all" and env_id not in ZONED_ENV_IDS:
            raise EnvError(f"--zone {zone} needs an env with goal zones ({', '.join(ZONED_ENV_IDS)}); {env_id} has none")
        import mujoco

        self.env_id, self.zone = env_id, zone
        self._mj = mujoco
        self.gym_env = _gym_env(env_id)
        self.sim = self.gym_env.unwrapped
        m = self.model = self.sim.model
        self.data = self.sim.data
        self.has_object = bool(self.sim.has_object)
        self.distance_threshold = float(self.sim.distance_threshold)
        self.dt = N_SUBSTEPS * m.opt.timestep
        self.obs_dim = 25 if self.has_object else 10

        name2id = mujoco.mj_name2id
        self._grip_site = name2id(m, mujoco.mjtObj.mjOBJ_SITE, "robot0:grip")
        weld = int(np.flatnonzero(m.eq_type == mujoco.mjtEq.mjEQ_WELD)[0])
        a, b = int(m.eq_obj1id[weld]), int(m.eq_obj2id[weld])
        self._mocap_id, self._welded_body = (m.body_mocapid[a], b) if m.body_mocapid[a] != -1 else (m.body_mocapid[b], a)
        fingers = [name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in ("robot0:r_gripper_finger_joint", "robot0:l_gripper_finger_joint")]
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
        self._obs = None
        self.exact_contact = False  # True: scan every substep, no distance gate (tests compare the two)
        self.track_contact = True   # False: no contact scan at all (`contact` is always False); ~15% faster steps
        if seed is not None:
            self.reset(seed=seed)

    # -- reset ------------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> dict[str, np.ndarray]:
        """gymnasium-robotics' reset; in a zone, goals are redrawn from the env's RNG until inside."""
        self.sim.reset(seed=seed)
        goal = self.sim.goal
        while not goal_in_zone(goal, self.zone):
            goal = self.sim._sample_goal().copy()
        self.sim.goal = self.goal = goal
        self._obs = self._observe()
        return self._obs

    # -- step -------------------------------------------------------------------------------
    def step(self, action) -> FetchStep:
        """Apply `action` (4,), run 20 substeps, return the observation, reward, success, contact."""
        m, d, mj = self.model, self.data, self._mj
        action = np.clip(action, -1.0, 1.0)
        pos_delta = action[:3] * 0.05
        if m.nu:
            gripper = action[3] if not self.sim.block_gripper else 0.0
            d.ctrl[:] = np.where(self._act_bias, d.qpos[self._act_qposadr] + gripper, gripper)
        d.mocap_pos[self._mocap_id] = d.xpos[self._welded_body] + pos_delta
        d.mocap_quat[self._mocap_id] = d.xquat[self._welded_body] + (1.0, 0.0, 1.0, 0.0)
        contact = False
        if self.has_object and self.track_contact and (self.exact_contact or self._contact_possible()):
            for _ in range(N_SUBSTEPS):
                mj.mj_step(m, d)
                contact = contact or self._gripper_touches_object()
        else:
            mj.mj_step(m, d, nstep=N_SUBSTEPS)
        if self.sim.block_gripper:
            d.qpos[self._finger_qpos] = 0.0
            mj.mj_forward(m, d)
        obs = self._obs = self._observe()
        dist = float(np.linalg.norm(obs["achieved_goal"] - self.goal))  # the same expression as gymnasium-robotics
        return FetchStep(obs, 0.0 if dist <= self.distance_threshold else -1.0, dist < self.distance_threshold, contact)

    def _contact_possible(self) -> bool:
        o = self._obs["observation"]
        rel_disp = math.sqrt(o[14] * o[14] + o[15] * o[15] + o[16] * o[16])  # object-vs-gripper velp * dt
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
        object_velp = (self._jacp_obj @ d.qvel) * dt - grip_velp
        object_velr = (self._jacr_obj @ d.qvel) * dt
        obs = np.concatenate([grip_pos, object_pos, object_pos - grip_pos, gripper_state, object_rot,
                              object_velp, object_velr, grip_velp, gripper_vel])
        return {"observation": obs, "achieved_goal": object_pos, "desired_goal": self.goal.copy()}

    # -- helpers ----------------------------------------------------------------------------
    def gripper_pos(self) -> np.ndarray:
        return self.data.site_xpos[self._grip_site].copy()

    def close(self) -> None:
        self.gym_env.close()


def make_env(env_id: str, zone: str = "all", seed: int | None = None) -> FetchEnv:
    """A Fetch env (FetchReach/Push/PickAndPlace/Slide-v4) with goals restricted to `zone`."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    return FetchEnv(env_id, zone=zone, seed=seed)


def contact_bounds(contact: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(E, T) contact flags -> (any contact, first contact step, last contact step), each (E,)."""
    return contact.any(axis=1), np.argmax(contact, axis=1), contact.shape[1] - 1 - np.argmax(contact[:, ::-1], axis=1)
