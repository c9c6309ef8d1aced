"""The one rollout loop: collection, training rollouts and evaluation all call `rollout`."""

from __future__ import annotations

from functools import cache

import numpy as np
from threadpoolctl import ThreadpoolController

from kaoffline.data.schema import SIM_STATE_KEY
from kaoffline.envs import EPISODE_LENGTH, FetchEnv


def episode_seeds(seed: int, episode_index: int) -> tuple[int, np.random.Generator]:
    """Env reset seed and policy RNG of one episode: a function of (seed, index) only, so the
    same episodes come out whatever the number of workers or the point a run resumed from."""
    reset_seed = int(np.random.SeedSequence([seed, episode_index]).generate_state(1)[0])
    return reset_seed, np.random.default_rng([seed, episode_index, 1])


def rollout(
    env: FetchEnv,
    policy,
    reset_seed: int,
    rng: np.random.Generator,
    horizon: int = EPISODE_LENGTH,
    pictures: dict | None = None,
) -> dict[str, np.ndarray]:
    """Run one episode of `policy` (`act(obs, rng)`); return it in the dataset contract."""
    policy.reset()
    return rollout_batch(
        [env], lambda obs, rngs: policy.act(obs[0], rngs[0])[None], [reset_seed], [rng], horizon, pictures
    )[0]


def rollout_episodes(envs: list[FetchEnv], act_batch, seed: int, first_index: int) -> list[dict[str, np.ndarray]]:
    """Episodes first_index .. first_index + len(envs) - 1 of the run seeded `seed`, one per env,
    each seeded by `episode_seeds` (so an episode does not depend on which batch it ran in)."""
    seeds = [episode_seeds(seed, first_index + i) for i in range(len(envs))]
    return rollout_batch(envs, act_batch, [s for s, _ in seeds], [r for _, r in seeds])


@cache
def _blas() -> ThreadpoolController:
    return ThreadpoolController()


def rollout_batch(
    envs: list[FetchEnv],
    act_batch,
    reset_seeds: list[int],
    rngs: list[np.random.Generator],
    horizon: int = EPISODE_LENGTH,
    pictures: dict | None = None,
) -> list[dict[str, np.ndarray]]:
    """Run one episode in each env in lockstep, actions for all from one `act_batch(obs list, rngs)
    -> (n, 4)` call per step (a trained policy then does one matrix product per layer, not n);
    return the episodes in the dataset contract (float32 / bool arrays, T rows each), with the
    simulator state at reset (float64, the same on each row) under SIM_STATE_KEY.

    numpy's BLAS runs on one thread here: a policy forward on 2-10 rows gains nothing from
    OpenBLAS's threads, and they spin between products on the cores the simulator and the learner
    need (docs/performance.md; the same episodes, bit for bit).

    `pictures` {feature: picture(env) -> (H, W, 3) uint8}: each episode also holds, under each
    feature, the picture of every state s_0..s_T-1 (T, H, W, 3), as `ka collect --camera` records
    them (rendering reads the simulator, so the episodes are the same with or without)."""
    with _blas().limit(limits=1, user_api="blas"):
        return _rollout_batch(envs, act_batch, reset_seeds, rngs, horizon, pictures or {})


def _rollout_batch(
    envs: list[FetchEnv],
    act_batch,
    reset_seeds: list[int],
    rngs: list[np.random.Generator],
    horizon: int,
    pictures: dict,
) -> list[dict[str, np.ndarray]]:
    n, d = len(envs), envs[0].obs_dim
    obs = [env.reset(seed=s)[0] for env, s in zip(envs, reset_seeds)]
    initial = [env.get_sim_state() for env in envs]  # what replay restores (kaoffline.envs.replay)
    states = np.empty((n, horizon + 1, d), np.float32)
    achieved = np.empty((n, horizon + 1, 3), np.float32)
    actions = np.empty((n, horizon, 4), np.float32)
    rewards = np.empty((n, horizon, 1), np.float32)
    success = np.empty((n, horizon, 1), bool)
    contact = np.empty((n, horizon, 1), bool)
    for i, o in enumerate(obs):
        states[i, 0], achieved[i, 0] = o["observation"], o["achieved_goal"]
    frames = {k: [[draw(env)] for env in envs] for k, draw in pictures.items()}
    for t in range(horizon):
        u = np.asarray(act_batch(obs, rngs), dtype=np.float32)
        for i, env in enumerate(envs):
            # the horizon ends the episode, not `truncated`: `horizon` may differ from the env's limit
            o, r, _, _, info = env.step(u[i])
            obs[i] = o
            actions[i, t] = u[i]
            states[i, t + 1], achieved[i, t + 1] = o["observation"], o["achieved_goal"]
            rewards[i, t], success[i, t], contact[i, t] = r, info["is_success"], info["contact"]
            if t + 1 < horizon:
                for k, draw in pictures.items():
                    frames[k][i].append(draw(env))
    done = np.zeros((horizon, 1), bool)
    done[-1] = True
    return [
        {
            "observation.state": states[i, :-1],
            "observation.achieved_goal": achieved[i, :-1],
            "observation.desired_goal": np.repeat(env.goal[None].astype(np.float32), horizon, axis=0),
            "action": actions[i],
            "next.observation.state": states[i, 1:],
            "next.observation.achieved_goal": achieved[i, 1:],
            "next.reward": rewards[i],
            "next.success": success[i],
            "next.done": done.copy(),
            "complementary_info.contact": contact[i],
            SIM_STATE_KEY: np.repeat(initial[i][None], horizon, axis=0),
            **{k: np.stack(f[i]) for k, f in frames.items()},
        }
        for i, env in enumerate(envs)
    ]
