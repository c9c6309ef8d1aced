"""Dataset -> annotated dataset: the columns `ka annotate` writes for each goal variant.

For each goal variant — `orig` (the episode's goal) and `final` (the hindsight goal: the episode's
last next achieved goal) — `kaoffline.credit.credit_episodes` fills the predicted-reward table of
every episode, detects the key action (eq. 1, Fig. 6) in episodes with at least one success under
that goal, and the chosen strategy (the `kaoffline.credit` registry) reassigns their rewards.
Failed episodes keep their rewards.
"""

from __future__ import annotations

import numpy as np

from kaoffline.credit import (
    CREDITING_STRATEGIES,
    VARIANTS,
    CreditConfig,
    assign,
    credit_episodes,
    variant_goals_and_rewards,
)
from kaoffline.envs import contact_bounds

# the names this module has always exported: the strategies `ka annotate` offers (read from the
# registry when used) and its config, which is the registry's
STRATEGIES = CREDITING_STRATEGIES
AnnotateConfig = CreditConfig

__all__ = [
    "STRATEGIES",
    "VARIANTS",
    "AnnotateConfig",
    "annotate_episodes",
    "annotation_features",
    "assign",
    "key_action_accuracy",
    "variant_goals_and_rewards",
]


def annotation_features(horizon: int, decisive: bool = False) -> dict[str, dict]:
    feats = {}
    for v in VARIANTS:
        feats[f"annotation.{v}.predicted_reward"] = {"dtype": "float32", "shape": (horizon,), "names": None}
        feats[f"annotation.{v}.key_action"] = {"dtype": "bool", "shape": (1,), "names": None}
        feats[f"annotation.{v}.credited"] = {"dtype": "bool", "shape": (1,), "names": None}
        feats[f"annotation.{v}.reward"] = {"dtype": "float32", "shape": (1,), "names": None}
        if decisive:
            feats[f"annotation.{v}.decisive"] = {"dtype": "bool", "shape": (1,), "names": None}
    return feats


def annotate_episodes(
    ep: dict[str, np.ndarray], predict_tables, cfg: CreditConfig, decisive: dict[str, np.ndarray] | None = None
) -> tuple[dict[str, np.ndarray], dict]:
    """Annotation columns (E, T, ...) for (E, T, ...) episode arrays, and a per-variant summary.

    `predict_tables(states, goals, actions) -> (E, T, p)` is the frozen predictor; `decisive[v]`
    (E,) the decisive steps under each variant (-1: none), written as annotation.v.decisive and
    credited by the oracle strategies.
    """
    out, summary = {}, {}
    for v, c in credit_episodes(ep, predict_tables, cfg, decisive).items():
        keys = c["keys"]
        t = np.arange(c["rewards"].shape[1])[None, :]
        out[f"annotation.{v}.predicted_reward"] = c["tables"].astype(np.float32)
        out[f"annotation.{v}.key_action"] = (t == keys[:, None])[..., None]
        out[f"annotation.{v}.credited"] = c["credited"][..., None]
        out[f"annotation.{v}.reward"] = c["rewards"][..., None]
        if decisive is not None:
            out[f"annotation.{v}.decisive"] = (t == decisive[v][:, None])[..., None]
        summary[v] = {
            "successful_episodes": int(c["successful"].sum()),
            "key_actions": int((keys >= 0).sum()),
            "keys": keys,
            "detected": c["detected"],
            "successful": c["successful"],
            "successful_from_start": c["r01"][:, 0] == 1,
        }
    return out, summary


def key_action_accuracy(keys: np.ndarray, contact: np.ndarray, successful: np.ndarray, tolerance: int = 1) -> dict:
    """Share of successful episodes with contact whose key action lies within +-tolerance steps
    of the last gripper-object contact (Fig. 9 made a number), and the share whose key action lies
    inside the contact span [first contact - tolerance, last contact + tolerance]."""
    any_contact, first, last = contact_bounds(contact)
    eligible = successful & any_contact
    hit = eligible & (keys >= 0) & (np.abs(keys - last) <= tolerance)
    in_span = eligible & (keys >= first - tolerance) & (keys <= last + tolerance)
    n = int(eligible.sum())
    return {
        "episodes": n,
        "within_tolerance": int(hit.sum()),
        "accuracy": (hit.sum() / n) if n else None,
        "tolerance_steps": tolerance,
        # pushes touch the object over several steps: also report keys inside the contact span
        "within_contact_span": int(in_span.sum()),
        "span_accuracy": (in_span.sum() / n) if n else None,
    }
