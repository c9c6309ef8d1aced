"""Null continuations from any step of a recorded episode, and the searches for its decisive step.

    from kaoffline.annotate.continuations import success_after
    c = success_after(env, initial_state, actions, final_success)["hold"]
    c.step                                  # the earliest t whose continuation ends in success

A null continuation from step t replays a_0..a_t (`kaoffline.envs.replay.ReplayedStates`), then
applies one fixed action until the episode's last step, and asks whether the episode ends in
success (`next.success` at the last step, as `ka eval` counts it). `success_after` gives that
outcome for each t (docs/decisive.md: the two continuations, and why); the pure function from
those outcomes to the decisive step is `kaoffline.credit.decisive`. A continuation stops early
once its outcome can no longer change (`settled`: the object cannot travel across the success
radius in the steps left, and the gripper touches nothing and is at rest or out of reach); the
test suite checks that the early answer equals the full rollout's.

Here, not in `credit`: it steps the simulator, and `credit` is pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kaoffline.envs.fetch import EPISODE_LENGTH, EnvError, FetchEnv
from kaoffline.envs.replay import ReplayedStates, with_goal

# The null continuations: the zero action holds the gripper where it is (the mocap target is set
# to the gripper's own pose plus zero; Push and Slide block the fingers); (0, 0, 1, 0) lifts it at
# full speed, clear of the object.
CONTINUATIONS = {"hold": np.zeros(4, np.float32), "lift": np.array([0.0, 0.0, 1.0, 0.0], np.float32)}
SEARCHES = ("scan", "first", "bisect")

# `settled`: a continuation's outcome is decided once no part of the gripper touches the object or
# can reach it, and the object cannot travel far enough to cross the success radius before the
# last step, at SAFETY times its largest speed of the last SETTLE_STEPS steps; and it lies flat at
# the height it rests at after reset (a box rocked onto an edge is slow at the top of its swing,
# then falls back). Nothing speeds a resting object up once the gripper is clear; its slowing is
# not relied on (Slide's puck slides, then rolls on at a constant speed, and creeps on its own
# when left alone). The test suite and `bench/decisive.py --study` check the early outcome
# against the full rollout's.
SETTLE_STEPS = 2
LIFT_M = 5e-4  # m a step up or down: the object tips, is lifted or falls (a wobbling puck: ~1e-4)
REST_HEIGHT_M = 5e-4  # m from the height at reset: the object lies on a face, not on an edge
GRIPPER_REST_M = 1e-4  # m a step: a held gripper drifts ~1e-5 (it can then give the object no speed)
SAFETY = 1.25
GAP_MARGIN_M = 5e-3
RADIUS_MARGIN_M = 1e-3


def object_travel_bound(objects: list[np.ndarray], remaining: int) -> float | None:
    """How far the object can still move in `remaining` steps (before SAFETY), from its positions
    after each step so far (newest last); None before SETTLE_STEPS steps or while it moves up or down."""
    k = SETTLE_STEPS
    if len(objects) <= k:
        return None
    steps = [objects[-i] - objects[-i - 1] for i in range(1, k + 1)]
    if max(abs(v[2]) for v in steps) > LIFT_M:
        return None
    return remaining * max(float(np.sqrt(v @ v)) for v in steps)


def rest_height(env: FetchEnv) -> float:
    """The object's height after reset, lying on the table (gymnasium-robotics' settled initial qpos)."""
    m, mj = env.model, env._mj
    return float(env.sim.initial_qpos[m.jnt_qposadr[mj.mj_name2id(m, mj.mjtObj.mjOBJ_JOINT, "object0:joint")] + 2])


def settled(
    env: FetchEnv,
    objects: list[np.ndarray],
    grippers: list[np.ndarray],
    gaps: list[float],
    remaining: int,
    rest_z: float,
) -> bool:
    """Whether a continuation's outcome can no longer change (the constants above): object and
    gripper positions and the gripper-object gap (`_gap`) after each step so far, newest last;
    `remaining` steps to go; `rest_z`: `rest_height(env)`."""
    travel = object_travel_bound(objects, remaining)
    if travel is None or abs(objects[-1][2] - rest_z) > REST_HEIGHT_M:
        return False
    dist = float(np.linalg.norm(objects[-1] - env.goal))
    if abs(dist - env.distance_threshold) <= SAFETY * travel + RADIUS_MARGIN_M:
        return False
    k = SETTLE_STEPS
    gripper_speed = max(float(np.linalg.norm(grippers[-i] - grippers[-i - 1])) for i in range(1, k + 1))
    if gripper_speed > GRIPPER_REST_M:  # a moving gripper must stay clear of everywhere the object can be
        # the gap's net change over the window: it jitters by ~1e-4 m a step as the puck wobbles
        approach = max(0.0, gaps[-k - 1] - gaps[-1]) / k
        if gaps[-1] <= SAFETY * (travel + remaining * approach) + GAP_MARGIN_M:
            return False
    return not env._gripper_touches_object()


def continuation_success(
    env: FetchEnv, state: np.ndarray, elapsed: int, kind: str, horizon: int = EPISODE_LENGTH, early_exit: bool = True
) -> tuple[bool, int]:
    """Restore `state` (after step `elapsed`), apply continuation `kind` up to step `horizon`;
    (success at the last step, steps simulated). With `early_exit` the rollout stops once
    `settled`, with the outcome the object's position then gives."""
    action = CONTINUATIONS[kind]
    env.set_sim_state(state, elapsed)
    d, site = env.data, env._obj_site
    objects: list[np.ndarray] = []
    grippers: list[np.ndarray] = []
    gaps: list[float] = []
    steps, todo = 0, horizon - elapsed
    rest_z = rest_height(env) if early_exit and env.has_object else 0.0
    while steps < todo:
        env.advance(action)
        steps += 1
        if early_exit and env.has_object:
            objects.append(d.site_xpos[site].copy())
            grippers.append(d.site_xpos[env._grip_site].copy())
            gaps.append(_gap(env))
            if settled(env, objects, grippers, gaps, todo - steps, rest_z):
                break
    dist = float(np.linalg.norm(d.site_xpos[site] - env.goal))  # the expression of FetchEnv.step
    return dist < env.distance_threshold, steps


GAP_CAP_M = 0.5  # mj_geomDistance reports at most this (farther is far enough)


def _gap(env: FetchEnv) -> float:
    """The smallest distance between a geom of the gripper and the object (MuJoCo's collision
    distance; bounding spheres overlap while the gripper is still centimetres off the puck)."""
    m, d, mj, obj = env.model, env.data, env._mj, env._obj_geom
    return min(mj.mj_geomDistance(m, d, int(g), obj, GAP_CAP_M, None) for g in env._grip_geoms)


@dataclass
class Continuations:
    """The outcomes of one null continuation from the steps of one episode."""

    kind: str
    success_after: np.ndarray  # (T,) int8: 1 success, 0 failure, -1 not evaluated
    step: int | None  # the search's decisive step (the earliest success; see `success_after`)
    steps: int  # env steps the continuations simulated (the replay not counted)


def success_after(
    env: FetchEnv,
    initial_state: np.ndarray,
    actions: np.ndarray,
    final_success: bool,
    kinds=tuple(CONTINUATIONS),
    search: str = "first",
    early_exit: bool = True,
    goal: np.ndarray | None = None,
    states: ReplayedStates | None = None,
) -> dict[str, Continuations]:
    """For each null continuation kind: whether a_0..a_t then the continuation ends in success,
    for t in 0..T-1 (t = T-1 has no continuation: the recorded `final_success`).

    goal: success under this goal (float64 (3,)) instead of the episode's own, e.g. the hindsight
    goal of `ka annotate`'s `final` variant; `final_success` is then the outcome under it.
    states: the replayed states of this episode, shared between calls for several goals.

    search: "scan" evaluates every t (kaoffline.credit.decisive_step then gives the step and
    whether success is monotone); "first" evaluates t = 0, 1, ... up to the first success: the
    earliest success, exact whatever the shape, later t left unevaluated; "bisect" halves [0, T-1]
    to a failure followed by a success, the earliest success only where success is monotone in t
    (docs/decisive.md: how often it is not)."""
    if search not in SEARCHES:
        raise EnvError(f"search {search!r}: expected one of {', '.join(SEARCHES)}")
    for kind in kinds:
        if kind not in CONTINUATIONS:
            raise EnvError(f"continuation {kind!r}: expected one of {', '.join(CONTINUATIONS)}")
    t_len = len(actions)
    states = states if states is not None else ReplayedStates(env, initial_state, actions)
    out = {}
    for kind in kinds:
        s = np.full(t_len, -1, np.int8)
        s[t_len - 1] = bool(final_success)
        steps = 0

        def evaluate(t: int) -> bool:
            nonlocal steps
            if s[t] < 0:
                ok, n = continuation_success(env, with_goal(states.after(t), goal), t + 1, kind, t_len, early_exit)
                s[t], steps = ok, steps + n
            return bool(s[t])

        step = None
        if search == "bisect":
            if final_success:
                lo, hi = 0, t_len - 1  # invariant: s[hi] succeeds, every evaluated t < lo fails
                while lo < hi:
                    mid = (lo + hi) // 2
                    if evaluate(mid):
                        hi = mid
                    else:
                        lo = mid + 1
                step = hi
        else:
            for t in range(t_len):
                if evaluate(t) and step is None:
                    step = t
                    if search == "first":
                        break
        out[kind] = Continuations(kind, s, step, steps)
    return out


__all__ = [
    "CONTINUATIONS",
    "SEARCHES",
    "Continuations",
    "continuation_success",
    "object_travel_bound",
    "rest_height",
    "settled",
    "success_after",
]
