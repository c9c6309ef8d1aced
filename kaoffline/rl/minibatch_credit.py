"""Credit assignment inside the minibatch (Algorithm 1, lines 19-23), on `kaoffline.credit`.

After HER has picked each sampled transition's goal, the transitions whose episode succeeds
under that goal get the reward the strategy reassigns to their step; all others keep the reward
HER computed. Two ways to know the reassigned rewards:

- the two goal variants of the `final` strategy (episode goal, final achieved goal) are worked
  out once per stored episode (`variant_rewards`: the annotated dataset's columns, or the frozen
  predictor when an episode is stored), so the minibatch only looks them up;
- any other goal (`future`) runs the frozen predictor on the sampled episodes under that goal
  (`predicted_rewards`), as Algorithm 1 does. A relabelled goal is an achieved goal ag[j] of the
  same episode, so the key action is a function of (episode, j) and the frozen predictor: it is
  worked out the first time a minibatch draws the pair and kept in the replay's `future_keys`,
  so the predictor runs on a small share of the relabelled transitions an epoch samples
  (docs/performance.md).
"""

from __future__ import annotations

import numpy as np

from kaoffline.credit import CreditConfig, assign, converted_rewards, credit_episodes, detect_key_actions
from kaoffline.rl.buffer import UNKNOWN_KEY


def variant_rewards(
    episodes: dict[str, np.ndarray], predict_tables, cfg: CreditConfig
) -> tuple[np.ndarray, np.ndarray]:
    """(r_orig, r_final) (E, T): the rewards after credit assignment under the two goal variants,
    for episodes in the dataset contract — exactly the `annotation.<v>.reward` of `ka annotate`."""
    credited = credit_episodes(episodes, predict_tables, cfg)
    return credited["orig"]["rewards"], credited["final"]["rewards"]


def lookup_rewards(batch: dict[str, np.ndarray], episodes: dict[str, np.ndarray]) -> np.ndarray:
    """Rewards of a `final`-strategy minibatch from the stored variant rewards."""
    ep, t = batch["ep"], batch["t"]
    return np.where(batch["relabelled"], episodes["r_final"][ep, t], episodes["r_orig"][ep, t]).astype(np.float32)


def predicted_rewards(
    batch: dict[str, np.ndarray], episodes: dict[str, np.ndarray], predict_tables, cfg: CreditConfig, reward_fn
) -> np.ndarray:
    """Rewards of a minibatch whose goals are arbitrary (HER `future`): for every relabelled
    transition, the whole episode's rewards under its goal; where the episode succeeds, the key
    action from the predictor's table and the strategy's reassigned reward at the sampled step.
    Transitions that kept the episode goal use the stored `r_orig`.

    Where `episodes` holds `future_keys`, key actions are looked up there by (episode, goal index
    `goal_t`) and the predictor runs only on the pairs not worked out yet, once per pair."""
    r = batch["r"].copy()
    keep = ~batch["relabelled"]
    r[keep] = episodes["r_orig"][batch["ep"][keep], batch["t"][keep]]
    rows = np.flatnonzero(batch["relabelled"])
    if len(rows) == 0:
        return r
    ep, goal = batch["ep"][rows], batch["g"][rows]
    horizon = episodes["u"].shape[1]
    ep_rewards = np.asarray(reward_fn(episodes["ag"][ep, 1:], goal[:, None, :]), np.float32)  # (B, T)
    r01 = converted_rewards(ep_rewards, cfg.r_s)
    ok = r01.any(axis=1)
    if not ok.any():
        return r
    rows, ep, goal, ep_rewards, r01 = rows[ok], ep[ok], goal[ok], ep_rewards[ok], r01[ok]
    goal_t = batch["goal_t"][rows]
    known = episodes.get("future_keys")
    keys = known[ep, goal_t].astype(np.int64) if known is not None else np.full(len(rows), UNKNOWN_KEY)
    new = np.flatnonzero(keys == UNKNOWN_KEY)
    if len(new):
        _, first, back = np.unique(ep[new] * (horizon + 1) + goal_t[new], return_index=True, return_inverse=True)
        todo = new[first]  # one row per new (episode, goal index) pair
        goals = np.broadcast_to(goal[todo, None, :], (len(todo), horizon, goal.shape[-1]))
        tables = predict_tables(episodes["o"][ep[todo], :horizon], goals, episodes["u"][ep[todo]])
        found = detect_key_actions(tables, r01[todo], cfg.min_nominations)
        keys[new] = found[back.ravel()]
        if known is not None:
            known[ep[todo], goal_t[todo]] = found
    goals = np.broadcast_to(goal[:, None, :], (len(ep), horizon, goal.shape[-1]))
    new_rewards, _ = assign(ep_rewards, keys, goals, cfg)
    r[rows] = new_rewards[np.arange(len(rows)), batch["t"][rows]]
    return r
