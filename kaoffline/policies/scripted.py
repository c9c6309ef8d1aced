"""Scripted experts for FetchPush and FetchSlide, from the observation alone.

Observation layout (25): grip_pos 0:3, object_pos 3:6, object_rel_pos 6:9, gripper_state 9:11,
object_rot 11:14, object_velp 14:17, object_velr 17:20, grip_velp 20:23, gripper_vel 23:25.
An action moves the gripper's target by action[:3] * 0.05 m.
"""

from __future__ import annotations

import numpy as np

from kaoffline.envs.zones import reach_x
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
    behind_m = 0.07  # gripper-to-object-centre distance when lined up behind it
    hover_m = 0.08  # height above the object centre while moving around it
    push_dz_m = -0.01  # push a little below the object's centre, so it slides instead of tipping

    def reset(self) -> None:
        pass

    def act(self, obs, rng=None) -> np.ndarray:
        o, goal = obs["observation"], obs["desired_goal"]
        grip, obj = o[0:3], o[3:6]
        u, dist = _unit(goal[:2] - obj[:2])
        behind = obj[:2] - u * self.behind_m
        rel = grip[:2] - obj[:2]
        along = float(rel @ u)  # < 0: gripper is behind the object
        lateral = float(abs(rel[0] * u[1] - rel[1] * u[0]))
        push_z = obj[2] + self.push_dz_m
        action = np.zeros(4)
        if along < -0.04 and lateral < 0.015 and grip[2] < push_z + 0.015:  # push
            step = min(dist, 0.03)
            target = obj[:2] - u * (self.behind_m - 0.02) + u * step
            action[:3] = _toward([target[0], target[1], push_z], grip, gain=1.5)
            if dist < 0.01:
                action[:3] = 0.0
        elif np.linalg.norm(grip[:2] - behind) < 0.012:  # descend
            action[:3] = _toward([behind[0], behind[1], push_z], grip)
        elif grip[2] < obj[2] + self.hover_m - 0.02 and np.linalg.norm(rel) < 0.12:  # lift clear
            action[:3] = _toward([grip[0] - u[0] * 0.02, grip[1] - u[1] * 0.02, obj[2] + self.hover_m], grip)
        else:  # fly behind
            action[:3] = _toward([behind[0], behind[1], obj[2] + self.hover_m], grip)
        return action.astype(np.float32)


class SlideExpert:
    """Line up behind the puck, push it in steady contact, release it to coast to the goal.

    Measured in FetchSlide-v4 (puck teleported in front of a resting gripper, `bench/experts.py`
    reports the resulting success): a released puck coasts COAST_A * v^2 + COAST_B * v metres
    (v in metres per env step); the gripper moves GRIPPER_M_PER_ACTION metres per step per unit
    action; the closed fingers turn the puck unless the contact is offset sideways by
    OFFSET_BY_ANGLE for the push direction. The push accelerates gently (a hard hit bounces the
    puck off the fingers), steers by shifting the contact point against the measured heading
    error, and lets go once the puck is fast enough to coast the rest of the way; a puck that
    stops short, within reach, is pushed again.
    """

    name = "scripted-slide"
    COAST_A, COAST_B = 315.0, 1.25
    GRIPPER_M_PER_ACTION = 0.033
    PUCK_RADIUS_M = 0.025
    START_M = 0.05  # grip site to puck centre where a push starts (fingers ~1 cm away)
    ACCEL = 0.004  # m/step^2 ramp of the push speed
    REACH_MARGIN_M = 0.03  # release before the arm runs out of reach
    BOUNCE = 1.3
    START_TOL_M = 0.0015  # the puck's heading is set at first contact: line up to ~1 mm
    START_SPEED_M = 0.003  # ... with the gripper nearly at rest (m/step)
    RELEASE_FRACTION = 0.95
    STRIKE = False  # SlideStriker: one hit from a run-up instead of a steady push
    RETREAT = 0.5  # action magnitude backing away after the release
    STEER_GAIN = 0.01  # contact offset (m) per unit heading error (sine) per step
    # push direction (deg from +x) -> sideways contact offset (m, toward the right-hand normal)
    # at which the puck leaves straight along the push, measured
    ANGLES = (-45.0, -30.0, -15.0, 0.0, 15.0, 30.0, 45.0)
    OFFSET_BY_ANGLE = (-0.002, -0.002, -0.007, 0.0, 0.008, 0.001, 0.001)

    def __init__(self):
        self.reset()

    def reset(self) -> None:
        self.phase = "approach"
        self.push_dir = None
        self.v_cmd = 0.0
        self.offset = 0.0

    def coast_speed(self, dist: float) -> float:
        """Release speed (m/step) for the puck to coast `dist` metres."""
        a, b = self.COAST_A, self.COAST_B
        return float((-b + np.sqrt(b * b + 4 * a * max(dist, 0.0))) / (2 * a))

    def _initial_offset(self, u) -> float:
        return float(np.interp(np.degrees(np.arctan2(u[1], u[0])), self.ANGLES, self.OFFSET_BY_ANGLE))

    def act(self, obs, rng=None) -> np.ndarray:
        o, goal = obs["observation"], obs["desired_goal"]
        grip, obj = o[0:3], o[3:6]
        puck_v = o[14:16] + o[20:22]  # absolute object velocity * dt
        u, dist = _unit(goal[:2] - obj[:2])
        rel = grip[:2] - obj[:2]
        action = np.zeros(4)
        if self.phase == "coast":
            if np.linalg.norm(puck_v) < 1e-3 and dist > 0.02:
                self.phase = "approach"  # stopped short (or long): line up and push again
            elif np.linalg.norm(rel) < 0.12:
                action[:2] = -self.push_dir * self.RETREAT
        if self.phase == "push":
            u = self.push_dir
            normal = np.array([u[1], -u[0]])
            along, cross = float(rel @ u), float(rel @ normal)
            speed = float(puck_v @ u)
            if along > -0.03 or abs(cross - self.offset) > 0.02:
                # the puck slipped off or bounced ahead: let it coast if it is moving, else re-align
                self.phase = "coast" if np.linalg.norm(puck_v) > 0.005 else "approach"
            elif (speed > 0.003 and (self.STRIKE or speed >= self.RELEASE_FRACTION * self.coast_speed(dist))) or grip[
                0
            ] > reach_x(grip[1]) - self.REACH_MARGIN_M:
                self.phase, self.v_cmd = "coast", 0.0
                action[:2] = -u * self.RETREAT
            else:
                # the fingers bounce the puck ahead of them: it leaves ~BOUNCE x the gripper's speed
                self.v_cmd = min(
                    self.v_cmd + self.ACCEL, self.coast_speed(dist) / self.BOUNCE, self.GRIPPER_M_PER_ACTION
                )
                if np.linalg.norm(puck_v) > 0.004:
                    to_goal = _unit(goal[:2] - obj[:2])[0]
                    heading_err = float(_unit(puck_v)[0] @ np.array([to_goal[1], -to_goal[0]]))
                    self.offset = float(np.clip(self.offset + self.STEER_GAIN * heading_err, -0.02, 0.02))
                target = obj[:2] - u * (self.PUCK_RADIUS_M + 0.015) + normal * self.offset
                err = target - grip[:2]
                close_gap = 0.0 if self.STRIKE else 0.5 * max(float(err @ u), 0.0)
                v = u * (self.v_cmd + close_gap) + normal * 0.5 * float(err @ normal)
                action[:2] = v / self.GRIPPER_M_PER_ACTION
        if self.phase == "approach":
            normal = np.array([u[1], -u[0]])
            offset = self._initial_offset(u)
            start = obj[:2] - u * self.START_M + normal * offset
            along, cross = float(rel @ u), float(rel @ normal)
            if np.linalg.norm(grip[:2] - start) < self.START_TOL_M and np.linalg.norm(o[20:22]) < self.START_SPEED_M:
                self.phase, self.push_dir, self.v_cmd, self.offset = "push", u, 0.0, offset
            elif along > -0.035 and abs(cross) < 0.07:  # beside or ahead of the puck: go around
                side = normal * (0.08 if cross > 0 else -0.08)
                action[:2] = _toward(obj[:2] + side - u * 0.04, grip[:2])
            else:
                action[:2] = _toward(start, grip[:2], gain=0.9)
        action[2] = _toward([0, 0, obj[2]], [0, 0, grip[2]])[2]
        return np.clip(action, -1, 1).astype(np.float32)


class SlideStriker(SlideExpert):
    """The Slide expert's line-up, then a single hit from a run-up (the paper's Fig. 9 shows a
    policy that hits the puck): contact lasts about one step, so "the" key moment is sharp."""

    name = "scripted-slide-strike"
    STRIKE = True
    RETREAT = 1.0  # back off at full speed: a second touch would blur the hit
    START_M = 0.09
    ACCEL = 1.0


class SlideRandomStriker(SlideExpert):
    """The Slide expert's line-up, just behind the resting puck, then one hit whose strength is
    drawn at the hit (U(0.6, 1.4) x what the coast model asks for), then back off for good.

    Nothing before the hit tells how hard it will be, so the episode's outcome is decided by the
    action at the contact step alone. The other experts decide it earlier: the pusher over several
    contact steps, the striker in its run-up, whose speed the predictor reads off the state."""

    name = "scripted-slide-random-strike"
    START_TOL_M = START_SPEED_M = 0.004  # the action noise of a dataset (0.1) jitters the gripper ~3 mm a step
    STRENGTH = (0.6, 1.4)
    MIN_HIT_M = 0.012  # m/step: closes the ~1 cm gap within the hit's own step
    RETREAT = 1.0

    def reset(self) -> None:
        super().reset()
        self.hit_done = False

    def act(self, obs, rng=None) -> np.ndarray:
        if self.hit_done:  # one hit per episode: back off and lift clear, so nothing touches the puck again
            action = np.zeros(4, np.float32)
            action[:2], action[2] = -self.push_dir * self.RETREAT, 1.0
            return action
        if self.phase != "push":
            return super().act(obs, rng)
        o, goal = obs["observation"], obs["desired_goal"]
        dist = float(np.linalg.norm(goal[:2] - o[3:5]))
        factor = rng.uniform(*self.STRENGTH) if rng is not None else 1.0
        speed = np.clip(factor * self.coast_speed(dist) / self.BOUNCE, self.MIN_HIT_M, self.GRIPPER_M_PER_ACTION)
        action = np.zeros(4)
        action[:2] = self.push_dir * speed / self.GRIPPER_M_PER_ACTION
        action[2] = _toward([0, 0, o[5]], [0, 0, o[2]])[2]
        self.phase, self.hit_done = "coast", True
        return np.clip(action, -1, 1).astype(np.float32)


def scripted_policy(env_id: str, variant: str = "scripted"):
    experts = {
        ("FetchPush", "scripted"): PushExpert,
        ("FetchSlide", "scripted"): SlideExpert,
        ("FetchSlide", "scripted-strike"): SlideStriker,
        ("FetchSlide", "scripted-random-strike"): SlideRandomStriker,
    }
    expert = experts.get((env_id.split("-")[0], variant))
    if expert is not None:
        return expert()
    raise PolicyError(
        f"no {variant} expert for {env_id}: scripted exists for FetchPush-v4 and FetchSlide-v4, "
        "scripted-strike and scripted-random-strike for FetchSlide-v4"
    )
