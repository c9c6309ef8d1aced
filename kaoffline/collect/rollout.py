"""The one rollout loop: collection, training rollouts and evaluation all call `rollout`."""

from __future__ import annotations

import numpy as np

from kaoffline.envs import EPISODE_LENGTH, FetchEnv


def episode_seeds(seed: int, episode_index: int) -> tuple[int, np.random.Generator]:
    """Env reset seed and policy RNG of one episode: a function of (seed, index) only, so the
    same episodes come out whatever the number of workers or the point a run resumed from."""
    reset_seed = int(np.random.SeedSequence([seed, episode_index]).generate_state(1)[0])
    return reset_seed, np.random.default_rng([seed, episode_index, 1])


def rollout(env: FetchEnv, policy, reset_seed: int, rng: np.random.Generator, horizon: int = EPISODE_LENGTH) -> dict[str, np.ndarray]:
    """Run one episode; return it in the dataset contract (float32 / bool arrays, T rows)."""
    obs = env.reset(seed=reset_seed)
    policy.reset()
    d = env.obs_dim
    states = np.empty((horizon + 1, d), np.float32)
    achieved = np.empty((horizon + 1, 3), np.float32)
    actions = np.empty((horizon, 4), np.float32)
    rewards = np.empty((horizon, 1), np.float32)
    success = np.empty((horizon, 1), bool)
    contact = np.empty((horizon, 1), bool)
    states[0], achieved[0] = obs["observation"], obs["achieved_goal"]
    for t in range(horizon):
        action = np.asarray(policy.act(obs, rng), dtype=np.float32)
        step = env.step(action)
        obs = step.obs
        actions[t] = action
        states[t + 1], achieved[t + 1] = obs["observation"], obs["achieved_goal"]
        rewards[t], success[t], contact[t] = step.reward, step.success, step.contact
    done = np.zeros((horizon, 1), bool)
    done[-1] = True
    return {
        "observation.state": states[:-1],
        "observation.achieved_goal": achieved[:-1],
        "observation.desired_goal": np.repeat(env.goal[None].astype(np.float32), horizon, axis=0),
        "action": actions,
        "next.observation.state": states[1:],
        "next.observation.achieved_goal": achieved[1:],
        "next.reward": rewards,
        "next.success": success,
        "next.done": done,
        "complementary_info.contact": contact,
    }
