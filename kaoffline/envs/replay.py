"""Exact replay of recorded episodes: from the simulator state at reset, and after any step.

    from kaoffline.envs.replay import replay_episode
    obs = replay_episode(env_id, zone, initial_state, actions)
    obs["observation"].astype("float32") == recorded observation.state   # bit for bit

A collected dataset carries each episode's simulator state at reset (SIM_STATE_KEY,
`FetchEnv.get_sim_state`). Restoring it and stepping the recorded (float32) actions with
`FetchEnv.step` repeats the collection's arithmetic, so every observation, reward, success and
contact flag comes out as recorded, given the same MuJoCo and gymnasium-robotics (the
provenance names the versions that recorded it; `tests/envs/test_replay.py` checks Push and
Slide). A dataset's episodes, read for replay: `kaoffline.data.replayable`; the null
continuations and decisive-step searches that start from the replayed states:
`kaoffline.annotate.continuations`.
"""

from __future__ import annotations

import numpy as np

from kaoffline.envs.fetch import EnvError, FetchEnv, make_env


def replay_episode(
    env_id: str, zone: str, initial_state: np.ndarray, actions: np.ndarray, env: FetchEnv | None = None
) -> dict[str, np.ndarray]:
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
    return {
        "observation": observation,
        "achieved_goal": achieved,
        "reward": reward,
        "success": success,
        "contact": contact,
    }


def _require_mid_episode(env: FetchEnv) -> None:
    if not env.restores_mid_episode:
        raise EnvError(
            f"{env.env_id}: continuations restore the state after a step, exact only in Reach, Push "
            "and Slide (FetchEnv.restores_mid_episode)"
        )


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

    def __init__(
        self,
        env: FetchEnv,
        initial_state: np.ndarray,
        actions: np.ndarray,
        recorded: np.ndarray | None = None,
        on_diverge=None,
    ):
        _require_mid_episode(env)
        self.env, self.actions = env, np.asarray(actions, dtype=np.float32)
        self.states = [np.asarray(initial_state, dtype=np.float64)]  # states[t]: before step t
        self.recorded, self.on_diverge, self.diverged = recorded, on_diverge, False

    def after(self, t: int) -> np.ndarray:
        while len(self.states) <= t + 1:
            k = len(self.states) - 1
            self.env.set_sim_state(self.states[k], k)
            o = self.env.step(self.actions[k])[0]
            if (
                self.recorded is not None
                and not self.diverged
                and k + 1 < len(self.recorded)
                and (o["observation"].astype(np.float32) != self.recorded[k + 1]).any()
            ):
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


__all__ = ["ReplayedStates", "episode_states", "replay_episode", "with_goal"]
