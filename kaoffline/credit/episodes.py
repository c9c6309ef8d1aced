"""Credit assignment over whole episodes, for the two goal variants `ka annotate` writes and the
trainer stores: `orig` (the episode's goal) and `final` (the hindsight goal: the episode's last
next achieved goal).

Under each variant the frozen predictor fills every episode's predicted-reward table, the key
action is detected (eq. 1, Fig. 6) in the episodes with at least one success under that goal, and
the strategy reassigns their rewards. Failed episodes keep their rewards. The oracle strategies
credit the decisive step instead of the detected key action (docs/decisive.md).
"""

from __future__ import annotations

import numpy as np

from kaoffline.credit.batched import detect_key_actions
from kaoffline.credit.core import converted_rewards
from kaoffline.credit.strategies import CreditError, assign, strategy
from kaoffline.envs import compute_reward

VARIANTS = ("orig", "final")


def variant_goals_and_rewards(ep: dict[str, np.ndarray], threshold: float) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{variant: (goals (E, T, 3), rewards (E, T))} for the episode goal and the final goal."""
    final = np.broadcast_to(ep["next.observation.achieved_goal"][:, -1:, :], ep["observation.desired_goal"].shape)
    return {
        "orig": (ep["observation.desired_goal"], ep["next.reward"][..., 0]),
        "final": (final, compute_reward(ep["next.observation.achieved_goal"], final, threshold)),
    }


def credit_episodes(
    ep: dict[str, np.ndarray], predict_tables, cfg, decisive: dict[str, np.ndarray] | None = None
) -> dict[str, dict[str, np.ndarray]]:
    """{variant: tables (E, T, p), r01, successful (E,), detected (E,) (the predictor's key action,
    -1: none), keys (E,) (the key action credited: `detected`, or the decisive step for a strategy
    whose keys are "decisive"), rewards (E, T) after credit assignment, credited (E, T)} for
    (E, T, ...) episodes in the dataset contract.

    `predict_tables(states, goals, actions) -> (E, T, p)` is the frozen predictor (None: no tables,
    for a strategy that detects nothing); `cfg` a CreditConfig; `decisive[v]` (E,) the decisive steps
    under each variant's goal (-1: none), which the oracle strategies credit."""
    s = strategy(cfg.strategy)
    if s.keys == "decisive" and decisive is None:
        raise CreditError(
            f"strategy {cfg.strategy!r} credits the decisive step: it needs the decisive steps of the "
            f"episodes (`ka annotate --strategy {cfg.strategy}` replays them)"
        )
    out = {}
    for v, (goals, rewards) in variant_goals_and_rewards(ep, cfg.threshold).items():
        r01 = converted_rewards(rewards, cfg.r_s)
        successful = r01.any(axis=1)
        tables = predict_tables(ep["observation.state"], goals, ep["action"]) if predict_tables else None
        detected = (
            np.where(successful, detect_key_actions(tables, r01, cfg.min_nominations), -1)
            if tables is not None
            else np.full(len(r01), -1, np.int64)
        )
        keys = np.where(successful, decisive[v], -1) if s.keys == "decisive" else detected
        new_rewards, credited = assign(rewards.astype(np.float32), keys, goals, cfg)
        out[v] = {
            "tables": tables,
            "r01": r01,
            "successful": successful,
            "detected": detected,
            "keys": keys,
            "rewards": new_rewards,
            "credited": credited,
        }
    return out
