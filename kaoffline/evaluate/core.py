"""Success statistics of evaluation episodes: rates, 95% intervals, per zone, final distances."""

from __future__ import annotations

import math

import numpy as np

from kaoffline.envs.zones import goal_zone


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95% Wilson score interval of a success rate (sound at 0% and 100%, unlike the normal one)."""
    if n == 0:
        return (float("nan"), float("nan"))
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def paired_difference(a, b, z: float = 1.959964) -> tuple[float, float, float]:
    """Mean success of `a` minus that of `b` over paired episodes (episode i of each had the same
    goal), with its 95% Wald interval for paired proportions: only the discordant pairs (one
    succeeded, the other failed) carry information, so it is narrower than two separate intervals."""
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    if a.shape != b.shape:
        raise ValueError(f"paired episodes: {a.shape} against {b.shape}")
    n = len(a)
    if n == 0:
        return (float("nan"), float("nan"), float("nan"))
    only_a, only_b = int((a & ~b).sum()), int((b & ~a).sum())
    d = (only_a - only_b) / n
    half = z * math.sqrt(max(only_a + only_b - n * d * d, 0.0)) / n
    return (d, d - half, d + half)


def success_summary(success: np.ndarray, goals: np.ndarray, final_distance: np.ndarray) -> dict:
    """`success_rate`, its interval, `n_episodes`, per-zone rates (near / far by the arm's reach)
    and the final object-goal distance of failures."""
    success = np.asarray(success, bool)
    n, k = len(success), int(success.sum())
    zones = goal_zone(goals)
    per_zone = {}
    for z in ("near", "far"):
        m = zones == z
        kz = int(success[m].sum())
        per_zone[z] = {
            "n_episodes": int(m.sum()),
            "success_rate": kz / m.sum() if m.any() else None,
            "ci95": list(wilson_interval(kz, int(m.sum()))) if m.any() else None,
        }
    fail_d = final_distance[~success]
    return {
        "n_episodes": n,
        "successes": k,
        "success_rate": k / n if n else None,
        "ci95": list(wilson_interval(k, n)),
        "zones": per_zone,
        "failure_final_distance": {
            "median": float(np.median(fail_d)) if len(fail_d) else None,
            "share_below_0.2m": float(np.mean(fail_d < 0.2)) if len(fail_d) else None,
        },
    }


def episode_outcomes(episodes: list[dict[str, np.ndarray]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(success at the last step, goal, final achieved-goal-to-goal distance) per episode."""
    success = np.array([bool(e["next.success"][-1, 0]) for e in episodes])
    goals = np.stack([e["observation.desired_goal"][0] for e in episodes])
    final = np.stack([e["next.observation.achieved_goal"][-1] for e in episodes])
    return success, goals, np.linalg.norm(final - goals, axis=1)
