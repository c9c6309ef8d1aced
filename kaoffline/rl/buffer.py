"""Episode-major replay buffer (T = 50 transitions per row), filled from datasets and rollouts.

Rows hold `o`, `ag` (T+1 entries: the state after the last action is kept), `g`, `u`, and,
where credit assignment has already been worked out for the two goal variants of the `final`
HER strategy, `r_orig` / `r_final` (the reassigned rewards under the episode goal and under the
final achieved goal), and `future_keys` (T+1 entries): the key action of the episode under the goal
ag[j], filled in by `kaoffline.rl.minibatch_credit.predicted_rewards` the first time a minibatch
relabels the episode with that goal (`UNKNOWN_KEY` until then, -1 for none). Oldest episodes are
overwritten first once `capacity` transitions are held.
"""

from __future__ import annotations

import numpy as np

UNKNOWN_KEY = -2  # a `future_keys` entry not worked out yet


def contract_to_rows(ep: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """(E, T, ...) episodes in the dataset contract -> the buffer's row layout."""
    return {
        "o": np.concatenate([ep["observation.state"], ep["next.observation.state"][:, -1:]], axis=1),
        "ag": np.concatenate([ep["observation.achieved_goal"], ep["next.observation.achieved_goal"][:, -1:]], axis=1),
        "g": ep["observation.desired_goal"],
        "u": ep["action"],
    }


class EpisodeBuffer:
    def __init__(
        self, obs_dim: int, horizon: int = 50, capacity: int = 1_000_000, goal_dim: int = 3, action_dim: int = 4
    ):
        self.horizon = horizon
        self.max_episodes = max(1, capacity // horizon)
        n, t = self.max_episodes, horizon
        # np.empty: pages are only touched as episodes arrive, so a 1e6 buffer costs what it holds
        self.data = {
            "o": np.empty((n, t + 1, obs_dim), np.float32),
            "ag": np.empty((n, t + 1, goal_dim), np.float32),
            "g": np.empty((n, t, goal_dim), np.float32),
            "u": np.empty((n, t, action_dim), np.float32),
            "r_orig": np.empty((n, t), np.float32),
            "r_final": np.empty((n, t), np.float32),
            "future_keys": np.empty((n, t + 1), np.int16),
        }
        self.stored = 0  # episodes ever stored

    def store(self, rows: dict[str, np.ndarray]) -> np.ndarray:
        """Store E episodes (row layout); returns the rows they went to."""
        e = len(rows["u"])
        idx = self.rows(self.stored, self.stored + e)
        for k, v in rows.items():
            self.data[k][idx] = v
        self.data["future_keys"][idx] = UNKNOWN_KEY  # a new episode in the row: nothing worked out for it yet
        self.stored += e
        return idx

    def episodes(self) -> dict[str, np.ndarray]:
        """Views of the held episodes (what the HER sampler draws from)."""
        return {k: v[: self.size] for k, v in self.data.items()}

    @property
    def size(self) -> int:
        """Episodes held."""
        return min(self.stored, self.max_episodes)

    @property
    def next(self) -> int:
        """The row the next episode goes to."""
        return self.stored % self.max_episodes

    def rows(self, first: int, stop: int) -> np.ndarray:
        """The rows holding the episodes stored first..stop-1 (counted from the first ever stored)."""
        return np.arange(first, stop) % self.max_episodes

    @property
    def transitions(self) -> int:
        return self.size * self.horizon
