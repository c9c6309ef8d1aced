"""A tiny fake goal env for HER and CA tests: a point on a line moves by its action; the achieved
goal is its position (padded to 3-D), success within 0.05 of the goal."""

import numpy as np

from kaoffline.envs import compute_reward

T = 10


def fake_episodes(n: int, seed: int = 0, obs_dim: int = 4) -> dict[str, np.ndarray]:
    """(E, T, ...) episodes in the dataset contract."""
    rng = np.random.default_rng(seed)
    u = rng.uniform(-1, 1, (n, T, 4)).astype(np.float32)
    pos = np.zeros((n, T + 1, 3), np.float32)
    pos[:, 1:, 0] = np.cumsum(0.1 * u[..., 0], axis=1)
    goal = np.zeros((n, T, 3), np.float32)
    goal[..., 0] = rng.uniform(-0.5, 0.5, (n, 1))
    obs = np.concatenate([pos, np.zeros((n, T + 1, obs_dim - 3), np.float32)], axis=-1)
    reward = compute_reward(pos[:, 1:], goal)[..., None]
    return {
        "observation.state": obs[:, :-1],
        "next.observation.state": obs[:, 1:],
        "observation.achieved_goal": pos[:, :-1],
        "next.observation.achieved_goal": pos[:, 1:],
        "observation.desired_goal": goal,
        "action": u,
        "next.reward": reward,
        "next.success": (reward == 0),
        "next.done": np.broadcast_to(np.arange(T)[None, :, None] == T - 1, reward.shape),
        "complementary_info.contact": np.zeros_like(reward, bool),
    }
