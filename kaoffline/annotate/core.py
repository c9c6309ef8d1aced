"""Dataset -> annotated dataset: predicted-reward tables, key actions and reassigned rewards.

For each goal variant — `orig` (the episode's goal) and `final` (the hindsight goal: the episode's
last next achieved goal) — the frozen predictor fills the predicted-reward table of every
episode, the key action is detected (eq. 1, Fig. 6) in episodes with at least one success
under that goal, and the chosen strategy reassigns their rewards (eq. 2 / Fig. 8, or by zone).
Failed episodes keep their rewards.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kaoffline.credit import R_FAILURE, R_SUCCESS, assign_ca1_batch, assign_ca2_batch, converted_rewards, detect_key_actions
from kaoffline.envs import compute_reward, contact_bounds
from kaoffline.envs.zones import goal_zone

STRATEGIES = ("ca1", "ca2", "zone")
VARIANTS = ("orig", "final")


@dataclass
class AnnotateConfig:
    strategy: str = "ca1"
    distribution_length: int = 5       # D (the paper's Push setting)
    offset_length: int | None = None   # O; None = all actions up to the first success (the paper)
    min_nominations: int = 2
    r_s: float = R_SUCCESS
    r_f: float = R_FAILURE
    threshold: float = 0.05


def annotation_features(horizon: int) -> dict[str, dict]:
    feats = {}
    for v in VARIANTS:
        feats[f"annotation.{v}.predicted_reward"] = {"dtype": "float32", "shape": (horizon,), "names": None}
        feats[f"annotation.{v}.key_action"] = {"dtype": "bool", "shape": (1,), "names": None}
        feats[f"annotation.{v}.credited"] = {"dtype": "bool", "shape": (1,), "names": None}
        feats[f"annotation.{v}.reward"] = {"dtype": "float32", "shape": (1,), "names": None}
    return feats


def variant_goals_and_rewards(ep: dict[str, np.ndarray], threshold: float) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{variant: (goals (E, T, 3), rewards (E, T))} for the episode goal and the final goal."""
    final = np.broadcast_to(ep["next.observation.achieved_goal"][:, -1:, :], ep["observation.desired_goal"].shape)
    return {
        "orig": (ep["observation.desired_goal"], ep["next.reward"][..., 0]),
        "final": (final, compute_reward(ep["next.observation.achieved_goal"], final, threshold)),
    }


def assign(rewards: np.ndarray, keys: np.ndarray, goals: np.ndarray, cfg: AnnotateConfig) -> tuple[np.ndarray, np.ndarray]:
    """The strategy over (E, T) rewards: CA_1, CA_2, or per episode by its goal's zone."""
    ca1 = lambda k: assign_ca1_batch(rewards, k, cfg.distribution_length, cfg.r_s, cfg.r_f)  # noqa: E731
    ca2 = lambda k: assign_ca2_batch(rewards, k, cfg.offset_length, cfg.r_s)  # noqa: E731
    if cfg.strategy == "ca1":
        return ca1(keys)
    if cfg.strategy == "ca2":
        return ca2(keys)
    near = goal_zone(goals[:, 0, :]) == "near"
    r1, c1 = ca1(np.where(near, keys, -1))
    r2, c2 = ca2(np.where(near, -1, keys))
    return np.where(near[:, None], r1, r2), c1 | c2


def annotate_episodes(ep: dict[str, np.ndarray], predict_tables, cfg: AnnotateConfig) -> tuple[dict[str, np.ndarray], dict]:
    """Annotation columns (E, T, ...) for (E, T, ...) episode arrays, and a per-variant summary.

    `predict_tables(states, goals, actions) -> (E, T, p)` is the frozen predictor.
    """
    out, summary = {}, {}
    for v, (goals, rewards) in variant_goals_and_rewards(ep, cfg.threshold).items():
        tables = predict_tables(ep["observation.state"], goals, ep["action"])
        r01 = converted_rewards(rewards, cfg.r_s)
        successful = r01.any(axis=1)
        keys = np.where(successful, detect_key_actions(tables, r01, cfg.min_nominations), -1)
        new_rewards, credited = assign(rewards.astype(np.float32), keys, goals, cfg)
        t = np.arange(rewards.shape[1])[None, :]
        out[f"annotation.{v}.predicted_reward"] = tables.astype(np.float32)
        out[f"annotation.{v}.key_action"] = (t == keys[:, None])[..., None]
        out[f"annotation.{v}.credited"] = credited[..., None]
        out[f"annotation.{v}.reward"] = new_rewards[..., None]
        summary[v] = {"successful_episodes": int(successful.sum()), "key_actions": int((keys >= 0).sum()),
                      "keys": keys, "successful": successful, "successful_from_start": r01[:, 0] == 1}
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
    return {"episodes": n, "within_tolerance": int(hit.sum()), "accuracy": (hit.sum() / n) if n else None,
            "tolerance_steps": tolerance,
            # pushes touch the object over several steps: also report keys inside the contact span
            "within_contact_span": int(in_span.sum()), "span_accuracy": (in_span.sum() / n) if n else None}
