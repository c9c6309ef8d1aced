"""Exact replay of recorded episodes, and null continuations from any step of them.

    from kaoffline.envs.replay import replay_episode, load_replay, success_after
    ep = load_replay("datasets/slide")                 # states at reset, actions, recorded outcomes
    obs = replay_episode(ep.env_id, ep.zone, ep.initial_states[0], ep.actions[0])
    obs["observation"].astype("float32") == recorded observation.state   # bit for bit

A collected dataset carries each episode's simulator state at reset (SIM_STATE_KEY,
`FetchEnv.get_sim_state`). Restoring it and stepping the recorded (float32) actions with
`FetchEnv.step` repeats the collection's arithmetic, so every observation, reward, success and
contact flag comes out as recorded, given the same MuJoCo and gymnasium-robotics (the
provenance names the versions that recorded it; `tests/envs/test_replay.py` checks Push and
Slide).

A null continuation from step t replays a_0..a_t, then applies one fixed action until the
episode's last step, and asks whether the episode ends in success (`next.success` at the last
step, as `ka eval` counts it). `success_after` gives that outcome for each t (docs/decisive.md:
the two continuations, and why). A continuation stops early once its outcome can no longer change
(`settled`: the object cannot travel across the success radius in the steps left, and the gripper
touches nothing and is at rest or out of reach); the test suite checks that the early answer
equals the full rollout's.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kaoffline.data.schema import SIM_STATE_KEY, DataError
from kaoffline.envs.fetch import EPISODE_LENGTH, EnvError, FetchEnv, make_env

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
LIFT_M = 5e-4           # m a step up or down: the object tips, is lifted or falls (a wobbling puck: ~1e-4)
REST_HEIGHT_M = 5e-4    # m from the height at reset: the object lies on a face, not on an edge
GRIPPER_REST_M = 1e-4   # m a step: a held gripper drifts ~1e-5 (it can then give the object no speed)
SAFETY = 1.25
GAP_MARGIN_M = 5e-3
RADIUS_MARGIN_M = 1e-3


class ReplayError(DataError):
    """A dataset that cannot be replayed (no simulator state, another layout) or whose replay
    does not reproduce it."""


# -- replay ---------------------------------------------------------------------------------------
def replay_episode(env_id: str, zone: str, initial_state: np.ndarray, actions: np.ndarray,
                   env: FetchEnv | None = None) -> dict[str, np.ndarray]:
    """Restore `initial_state`, step `actions` (T, 4) as recorded (float32); the episode as the
    env gave it: observation / achieved_goal (T + 1, ...) float64 (row t: before step t),
    reward (T,), success (T,), contact (T,). `env`: an env of `env_id` to reuse (else one is made)."""
    env = env if env is not None else make_env(env_id, zone=zone)
    if env.env_id != env_id:
        raise EnvError(f"replay of a {env_id} episode in a {env.env_id} env")
    actions = np.asarray(actions, dtype=np.float32)
    t_len = len(actions)
    o = env.set_sim_state(initial_state)
    observation = np.empty((t_len + 1, env.obs_dim))
    achieved = np.empty((t_len + 1, 3))
    reward, success, contact = np.empty(t_len), np.empty(t_len, bool), np.empty(t_len, bool)
    observation[0], achieved[0] = o["observation"], o["achieved_goal"]
    for t in range(t_len):
        o, reward[t], _, _, info = env.step(actions[t])
        observation[t + 1], achieved[t + 1] = o["observation"], o["achieved_goal"]
        success[t], contact[t] = info["is_success"], info["contact"]
    return {"observation": observation, "achieved_goal": achieved, "reward": reward, "success": success,
            "contact": contact}


# -- datasets -------------------------------------------------------------------------------------
@dataclass
class ReplayData:
    """The episodes of a dataset as replay needs them, (E, T, ...) arrays."""

    root: Path
    env_id: str
    zone: str
    initial_states: np.ndarray   # (E, D) float64
    actions: np.ndarray          # (E, T, 4) float32
    success: np.ndarray          # (E, T) recorded next.success
    observation: np.ndarray      # (E, T, obs_dim) recorded observation.state (float32)
    episode_index: np.ndarray    # (E,)


def collect_command(meta: dict, episodes: int | None = None) -> str:
    """The `ka collect` command that records these episodes again, simulator state included."""
    policy = meta.get("behaviour_policy") or {}
    parts = ["ka collect", f"--env {meta.get('env_id', 'ENV')}"]
    if meta.get("zone", "all") != "all":
        parts.append(f"--zone {meta['zone']}")
    spec = policy.get("spec", "POLICY") if isinstance(policy, dict) else "POLICY"
    parts.append(f"--policy {spec}")
    for key, flag in (("noise_std", "--noise-std"), ("random_eps", "--random-eps")):
        if isinstance(policy, dict) and policy.get(key):
            parts.append(f"{flag} {policy[key]}")
    parts += [f"--seed {meta.get('seed', 0)}", f"--episodes {episodes if episodes else 'N'}", "--out DIR"]
    return " ".join(parts)


def check_replayable(root: Path, features: dict, meta: dict, names: list[str], episodes: int | None = None) -> None:
    """Raise ReplayError unless the dataset's `features` (meta/info.json's) hold the simulator state
    at reset in `names`' layout; `episodes`: its episode count, for the `ka collect` command."""
    feature = features.get(SIM_STATE_KEY)
    if feature is None:
        raise ReplayError(f"{Path(root) / 'meta/info.json'}: no {SIM_STATE_KEY!r} feature (the simulator state "
                          f"at reset that replay starts from; collected before kaoffline recorded it); "
                          f"record it with `{collect_command(meta, episodes)}`")
    if feature.get("dtype") != "float64" or list(feature.get("shape", [])) != [len(names)]:
        raise ReplayError(f"{Path(root) / 'meta/info.json'}: feature {SIM_STATE_KEY!r} is "
                          f"{feature.get('dtype')}{tuple(feature.get('shape', []))}, expected float64({len(names)},) "
                          f"for {meta.get('env_id')} (a conversion lost precision?); "
                          f"record it with `{collect_command(meta, episodes)}`")
    if feature.get("names") not in (None, names):
        recorded = (meta.get("packages") or {}).get("mujoco", "unknown")
        raise ReplayError(f"{Path(root) / 'meta/info.json'}: feature {SIM_STATE_KEY!r} has another value layout "
                          f"than this MuJoCo's for {meta.get('env_id')} (recorded with mujoco {recorded}); "
                          f"replay with that version, or record again with `{collect_command(meta, episodes)}`")


def load_replay(root: str | Path, env: FetchEnv | None = None) -> ReplayData:
    """A dataset's episodes for replay; ReplayError (one line) when it lacks the simulator state."""
    from kaoffline.data.episodes import episodes_array
    from kaoffline.data.reader import read_frames, read_info, read_provenance

    root = Path(root)
    info, meta = read_info(root), read_provenance(root)
    replayable_env(root, info.get("features", {}), meta, info.get("total_episodes"), env)
    frames = read_frames(root, columns=[SIM_STATE_KEY, "action", "next.success", "observation.state", "frame_index"])
    return replay_data(root, meta, episodes_array(frames, str(root)))


def _env_id(root: Path, meta: dict) -> str:
    env_id = meta.get("env_id")
    if not isinstance(env_id, str):
        raise ReplayError(f"{root / 'meta/kaoffline.json'}: no 'env_id' (expected the Fetch env that recorded it)")
    return env_id


def replay_env(root: str | Path, meta: dict) -> FetchEnv:
    """The env (and goal zone) that recorded a dataset, from its provenance."""
    return make_env(_env_id(Path(root), meta), zone=meta.get("zone", "all"))


def replayable_env(root: str | Path, features: dict, meta: dict, episodes: int | None = None,
                   env: FetchEnv | None = None) -> FetchEnv:
    """`replay_env` (or `env`), once `check_replayable` has accepted the dataset for it."""
    env = env if env is not None else replay_env(root, meta)
    check_replayable(Path(root), features, meta, env.sim_state_names(), episodes)
    return env


def replay_data(root: str | Path, meta: dict, ep: dict[str, np.ndarray]) -> ReplayData:
    """ReplayData from (E, T, ...) episode arrays already read (with SIM_STATE_KEY, action,
    next.success, observation.state, frame_index, episode_index) of a dataset that
    `check_replayable` accepted."""
    root = Path(root)
    states = ep[SIM_STATE_KEY]
    if not (states == states[:, :1]).all():
        raise ReplayError(f"{root}: {SIM_STATE_KEY!r} differs between frames of one episode (expected the state "
                          "at reset on every frame)")
    if not (ep["frame_index"] == np.arange(ep["frame_index"].shape[1])).all():
        raise ReplayError(f"{root}: episodes do not start at frame 0 (replay starts from the state at reset)")
    return ReplayData(root, _env_id(root, meta), meta.get("zone", "all"), states[:, 0], ep["action"],
                      ep["next.success"][..., 0].astype(bool), ep["observation.state"], ep["episode_index"][:, 0])


def check_replay(data: ReplayData, episode: int, replayed: dict[str, np.ndarray]) -> None:
    """Raise ReplayError unless `replayed` (replay_episode of episode row `episode`) reproduces the
    recorded observations and successes."""
    rec = data.observation[episode]
    got = replayed["observation"][:-1].astype(np.float32)
    bad = np.flatnonzero((got != rec).any(axis=1))
    if len(bad) or (replayed["success"] != data.success[episode]).any():
        t = int(bad[0]) if len(bad) else int(np.flatnonzero(replayed["success"] != data.success[episode])[0])
        raise ReplayError(f"{data.root}: episode {int(data.episode_index[episode])} replays differently from step {t} "
                          "(another MuJoCo or gymnasium-robotics than recorded it? see meta/kaoffline.json 'packages')")


# -- continuations ------------------------------------------------------------------------------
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


def settled(env: FetchEnv, objects: list[np.ndarray], grippers: list[np.ndarray], gaps: list[float],
            remaining: int, rest_z: float) -> bool:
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


def continuation_success(env: FetchEnv, state: np.ndarray, elapsed: int, kind: str,
                         horizon: int = EPISODE_LENGTH, early_exit: bool = True) -> tuple[bool, int]:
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
    success_after: np.ndarray   # (T,) int8: 1 success, 0 failure, -1 not evaluated
    step: int | None            # the search's decisive step (the earliest success; see `success_after`)
    steps: int                  # env steps the continuations simulated (the replay not counted)


def _require_mid_episode(env: FetchEnv) -> None:
    if not env.restores_mid_episode:
        raise EnvError(f"{env.env_id}: continuations restore the state after a step, exact only in Reach, Push "
                       "and Slide (FetchEnv.restores_mid_episode)")


def episode_states(env: FetchEnv, initial_state: np.ndarray, actions: np.ndarray) -> list[np.ndarray]:
    """The state after each step t = 0..T-1 of the recorded actions, replayed from the reset state."""
    _require_mid_episode(env)
    env.set_sim_state(initial_state)
    out = []
    for a in np.asarray(actions, dtype=np.float32):
        env.step(a)
        out.append(env.get_sim_state())
    return out


class ReplayedStates:
    """The states after steps 0..t, replayed on demand up to the largest t asked for. Continuations
    run in the same env in between, so each replay step restores the state before it first.
    `recorded` (T, obs_dim) float32 observations: each replayed step is checked against them
    (`on_diverge(t)` is called on the first difference), which costs nothing but a comparison."""

    def __init__(self, env: FetchEnv, initial_state: np.ndarray, actions: np.ndarray,
                 recorded: np.ndarray | None = None, on_diverge=None):
        _require_mid_episode(env)
        self.env, self.actions = env, np.asarray(actions, dtype=np.float32)
        self.states = [np.asarray(initial_state, dtype=np.float64)]  # states[t]: before step t
        self.recorded, self.on_diverge, self.diverged = recorded, on_diverge, False

    def after(self, t: int) -> np.ndarray:
        while len(self.states) <= t + 1:
            k = len(self.states) - 1
            self.env.set_sim_state(self.states[k], k)
            o = self.env.step(self.actions[k])[0]
            if self.recorded is not None and not self.diverged and k + 1 < len(self.recorded) and \
                    (o["observation"].astype(np.float32) != self.recorded[k + 1]).any():
                self.diverged = True
                self.on_diverge(k + 1)
            self.states.append(self.env.get_sim_state())
        return self.states[t + 1]


def with_goal(state: np.ndarray, goal: np.ndarray | None) -> np.ndarray:
    """`state` (get_sim_state) with another goal in its last three values: the continuation's
    outcome is then success under that goal (the physics does not read the goal)."""
    if goal is None:
        return state
    out = np.array(state, dtype=np.float64, copy=True)
    out[-3:] = goal
    return out


def success_after(env: FetchEnv, initial_state: np.ndarray, actions: np.ndarray, final_success: bool,
                  kinds=tuple(CONTINUATIONS), search: str = "first", early_exit: bool = True,
                  goal: np.ndarray | None = None, states: ReplayedStates | None = None) -> dict[str, Continuations]:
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


__all__ = ["CONTINUATIONS", "SEARCHES", "Continuations", "ReplayData", "ReplayError", "ReplayedStates", "check_replay",
           "check_replayable", "collect_command", "continuation_success", "episode_states", "load_replay",
           "replay_data", "replay_env", "replay_episode", "replayable_env", "rest_height", "settled", "success_after"]
