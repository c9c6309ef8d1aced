"""Scripted experts for FetchPush and FetchSlide, from the observation alone.

Observation layout (25): grip_pos 0:3, object_pos 3:6, object_rel_pos 6:9, gripper_state 9:11,
object_rot 11:14, object_velp 14:17, object_velr 17:20, grip_velp 20:23, gripper_vel 23:25.
An action moves the gripper's target by action[:3] * 0.05 m.
"""

from __future__ import annotations

import numpy as np

from kaoffline.policies.base import PolicyError

STEP_M = 0.05  # metres of gripper target per unit action


def _toward(target, current, gain: float = 1.0) -> np.ndarray:
    return np.clip(gain * (np.asarray(target) - np.asarray(current)) / STEP_M, -1.0, 1.0)


def _unit(v) -> tuple[np.ndarray, float]:
    n = float(np.linalg.norm(v))
    return (v / n if n > 1e-9 else np.array([1.0, 0.0])), n


class PushExpert:
    """Get behind the object (seen from the goal), come down beside it, push it to the goal."""

    name = "scripted-push"
    behind_m = 0.07      # gripper-to-object-centre distance when lined up behind it
    hover_m = 0.08       # height above the object centre while moving around it
    push_dz_m = -0.01    # push a little below the object's centre, so it slides instead of tipping

    def reset(self) -> None:
        pass

    def act(self, obs, rng=None) -> np.ndarray:
        o, goal = obs["observation"], obs["desired_goal"]
        grip, obj = o[0:3], o[3:6]
        u, dist = _unit(goal[:2] - obj[:2])
        behind = obj[:2] - u * self.behind_m
        rel = grip[:2] - obj[:2]
        along = float(rel @ u)                                   # < 0: gripper is behind the object
        lateral = float(abs(rel[0] * u[1] - rel[1] * u[0]))
        push_z = obj[2] + self.push_dz_m
        action = np.zeros(4)
        if along < -0.04 and lateral < 0.015 and grip[2] < push_z + 0.015:       # push
            step = min(dist, 0.03)
            target = obj[:2] - u * (self.behind_m - 0.02) + u * step
            action[:3] = _toward([target[0], target[1], push_z], grip, gain=1.5)
            if dist < 0.01:
                action[:3] = 0.0
        elif np.linalg.norm(grip[:2] - behind) < 0.012:                           # descend
            action[:3] = _toward([behind[0], behind[1], push_z], grip)
        elif grip[2] < obj[2] + self.hover_m - 0.02 and np.linalg.norm(rel) < 0.12:  # lift clear
            action[:3] = _toward([grip[0] - u[0] * 0.02, grip[1] - u[1] * 0.02, obj[2] + self.hover_m], grip)
        else:                                                                     # fly behind
            action[:3] = _toward([behind[0], behind[1], obj[2] + self.hover_m], grip)
        return action.astype(np.float32)


class SlideExpert:
    """Line up behind the puck on the goal line, push it up to speed, then let it slide.

    A released puck slides ~ SLIDE_M_PER_V2 * v^2 metres (v in metres per env step, measured in
    FetchSlide-v4), so the expert pushes along the goal line, steering as the Push expert does,
    until the puck's speed is enough for the remaining distance, then pulls the gripper back.
    """

    name = "scripted-slide"
    behind_m = 0.06
    hover_m = 0.0  # the Slide gripper cannot rise above the puck: go around it on the table
    SLIDE_M_PER_V2 = 300.0

    def __init__(self):
        self.reset()

    def reset(self) -> None:
        self.released = False
        self.release_dir = None

    def act(self, obs, rng=None) -> np.ndarray:
        o, goal = obs["observation"], obs["desired_goal"]
        grip, obj = o[0:3], o[3:6]
        u, dist = _unit(goal[:2] - obj[:2])
        rel = grip[:2] - obj[:2]
        along = float(rel @ u)
        cross = float(rel[0] * u[1] - rel[1] * u[0])
        puck_v = o[14:16] + o[20:22]  # absolute object velocity * dt
        speed_along = float(puck_v @ u)
        action = np.zeros(4)
        if self.released:
            action[:2] = -self.release_dir  # back away along the push line; never chase the puck
        elif along < -0.035 and abs(cross) < 0.012:
            if speed_along > 0 and self.SLIDE_M_PER_V2 * speed_along**2 >= dist:
                self.released, self.release_dir = True, u
                action[:2] = -u
            else:
                v_needed = np.sqrt(dist / self.SLIDE_M_PER_V2)
                target = obj[:2] - u * (self.behind_m - 0.03) + u * v_needed * 1.5
                action[:2] = _toward(target, grip[:2], gain=1.5)
        else:
            behind = obj[:2] - u * self.behind_m
            if along > -0.03 and abs(cross) < 0.06:  # beside or ahead of the puck: go around
                side = np.array([u[1], -u[0]]) * (0.07 if cross > 0 else -0.07)
                action[:2] = _toward(obj[:2] + side - u * 0.03, grip[:2])
            else:
                action[:2] = _toward(behind, grip[:2])
        action[2] = _toward([0, 0, obj[2]], [0, 0, grip[2]])[2]
        return np.clip(action, -1, 1).astype(np.float32)


def scripted_policy(env_id: str):
    if env_id.startswith("FetchPush"):
        return PushExpert()
    if env_id.startswith("FetchSlide"):
        return SlideExpert()
    raise PolicyError(f"no scripted expert for {env_id}: scripted policies exist for FetchPush-v4 and FetchSlide-v4")
