"""Hindsight experience replay: the reference sampler as one pure function.

    batch = sample_her_transitions(episodes, 256, rng, compute_reward, strategy="future")

`episodes` is episode-major: `o` (N, T+1, d) and `ag` (N, T+1, 3) include the state after the
last action, `g` (N, T, 3) and `u` (N, T, 4). With probability `relabel_p` (0.8 = k 4 in the
reference: 1 - 1/(1+k)) a transition's goal is replaced by an achieved goal of the same episode:
`future` draws it uniformly from ag[t+1 .. T], `final` takes ag[T]. The reward is recomputed
from the next achieved goal with the injected `reward_fn`, so relabelling needs no live env.
"""

from __future__ import annotations

import numpy as np

HER_STRATEGIES = ("future", "final", "none")


def relabel_probability(replay_k: int) -> float:
    """The reference's future_p = 1 - 1 / (1 + k)."""
    return 1.0 - 1.0 / (1.0 + replay_k)


def sample_her_transitions(
    episodes: dict[str, np.ndarray],
    batch_size: int,
    rng: np.random.Generator,
    reward_fn,
    strategy: str = "future",
    relabel_p: float = 0.8,
) -> dict[str, np.ndarray]:
    """A minibatch of (o, g, u, r, o2) with HER goals; also `ep`, `t` (where each came from),
    `relabelled` (bool) and `goal_t` (the index into ag the goal came from, -1 if not relabelled)."""
    n_episodes, horizon = episodes["u"].shape[:2]
    ep = rng.integers(0, n_episodes, batch_size)
    t = rng.integers(0, horizon, batch_size)
    g = episodes["g"][ep, t].copy()
    relabelled = rng.random(batch_size) < relabel_p if strategy != "none" else np.zeros(batch_size, bool)
    if strategy == "future":
        goal_t = t + 1 + (rng.random(batch_size) * (horizon - t)).astype(np.int64)  # uniform in t+1 .. T
    elif strategy in ("final", "none"):
        goal_t = np.full(batch_size, horizon)
    else:
        raise ValueError(f"unknown HER strategy {strategy!r}: expected one of {', '.join(HER_STRATEGIES)}")
    goal_t = np.where(relabelled, goal_t, -1)
    g[relabelled] = episodes["ag"][ep[relabelled], goal_t[relabelled]]
    ag2 = episodes["ag"][ep, t + 1]
    return {
        "o": episodes["o"][ep, t],
        "o2": episodes["o"][ep, t + 1],
        "ag": episodes["ag"][ep, t],
        "ag2": ag2,
        "g": g,
        "u": episodes["u"][ep, t],
        "r": np.asarray(reward_fn(ag2, g), np.float32),
        "ep": ep,
        "t": t,
        "relabelled": relabelled,
        "goal_t": goal_t,
    }
