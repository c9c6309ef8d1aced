"""The paper's formulas (section III-B), one function each, numpy in and numpy out.

Indexing: `table[t, j]` is the prediction made from input t = (s_t, g, a_t) of the
converted reward at index i = t + j, i.e. P_{t, r_{t+j}}; p = table.shape[1] is the prediction
length. Rewards are per transition: `rewards[t]` is r_t, the reward of action a_t.

The single-episode functions below are the reference: short loops that read like the paper.
`kaoffline.credit.batched` computes the same over many episodes at once and is tested equal.
"""

from __future__ import annotations

import numpy as np

from kaoffline.envs.zones import goal_zone

R_SUCCESS, R_FAILURE = 0.0, -1.0


def converted_rewards(rewards, r_s: float = R_SUCCESS) -> np.ndarray:
    """Converted rewards r01_t = 1 if r_t == r_s else 0 (section III-B, Fig. 4, third row)."""
    return (np.asarray(rewards) == r_s).astype(np.float32)


def reward_labels(rewards01, horizon: int) -> np.ndarray:
    """Training labels of the rewards-prediction model (Fig. 4).

    Row t = (r01_t, ..., r01_{t+horizon-1}); past the episode end the last reward is repeated.
    (T,) -> (T, horizon); leading dimensions, e.g. episodes (E, T), are kept.
    """
    r = np.asarray(rewards01, dtype=np.float32)
    t_len = r.shape[-1]
    idx = np.minimum(np.arange(t_len)[:, None] + np.arange(horizon)[None, :], t_len - 1)
    return r[..., idx]


def differential_table(table) -> np.ndarray:
    """Differential predicted rewards (eq. 1, Fig. 6), in the table's own (t, j) layout.

    dP[t, j] = P_{t, i} - P_{t-1, i} with i = t + j, where P_{t-1, i} exists (t >= 1 and
    j + 1 < p, i.e. i <= t - 1 + p - 1); 0 where it does not.
    """
    table = np.asarray(table, dtype=np.float64)
    d = np.zeros_like(table)
    d[1:, :-1] = table[1:, :-1] - table[:-1, 1:]
    return d


def key_action_candidates(table, rewards01) -> dict[int, int]:
    """Key-action candidates (Fig. 6): for every reward index i with r01_i = 1 inside the
    episode, the input t (among t <= i that predict i, i.e. i - t < p) with the largest
    differential dP_{t, i} (eq. 1); ties go to the later timestep.
    """
    d = differential_table(table)
    p = d.shape[1]
    candidates = {}
    for i in np.flatnonzero(np.asarray(rewards01) == 1):
        best_t, best = None, -np.inf
        for t in range(max(0, i - p + 1), i + 1):
            if d[t, i - t] >= best:  # >=: a tie goes to the later t
                best_t, best = t, d[t, i - t]
        candidates[int(i)] = best_t
    return candidates


def detect_key_action(table, rewards01, min_nominations: int = 2) -> int | None:
    """The key action (section III-B-2): the most nominated key-action candidate, ties to the
    later timestep; None when it is nominated fewer than `min_nominations` times (the paper: 2).
    """
    counts: dict[int, int] = {}
    for t in key_action_candidates(table, rewards01).values():
        counts[t] = counts.get(t, 0) + 1
    if not counts:
        return None
    key = max(counts, key=lambda t: (counts[t], t))
    return key if counts[key] >= min_nominations else None


def assign_ca1(
    rewards, key: int, distribution_length: int, r_s: float = R_SUCCESS, r_f: float = R_FAILURE
) -> np.ndarray:
    """CA_1 (eq. 2, Fig. 7): R_i = r_s + ((r_f - r_s) / D) * i for i = 0..D-1, given to the
    actions k, k-1, ..., k-D+1 (stopping at the episode start). A reward already equal to r_s
    is never lowered.
    """
    out = np.array(rewards, dtype=np.float32, copy=True)
    for i in range(distribution_length):
        t = key - i
        if t < 0:
            break
        if out[t] != r_s:
            out[t] = r_s + ((r_f - r_s) / distribution_length) * i
    return out


def assign_ca2(rewards, key: int, offset_length: int | None = None, r_s: float = R_SUCCESS) -> np.ndarray:
    """CA_2 (Fig. 8): the actions from the key action k up to, not including, the first success
    at or after k get r_s, at most `offset_length` of them; None means all of them (the paper's
    setting: O = f - k, "all the actions in between plus the key action").
    """
    out = np.array(rewards, dtype=np.float32, copy=True)
    after = np.flatnonzero(out[key:] == r_s)
    if len(after) == 0:
        return out
    first_success = key + int(after[0])
    stop = first_success if offset_length is None else min(first_success, key + offset_length)
    out[key:stop] = r_s
    return out


def assign_zone(
    rewards,
    key: int,
    goal,
    distribution_length: int,
    offset_length: int | None = None,
    r_s: float = R_SUCCESS,
    r_f: float = R_FAILURE,
) -> np.ndarray:
    """The paper's guideline as one strategy (section IV-B-5): CA_1 for a goal the arm can reach
    (near zone, `kaoffline.envs.reach_x`), CA_2 for a goal beyond its reach (far zone)."""
    if goal_zone(np.asarray(goal)) == "near":
        return assign_ca1(rewards, key, distribution_length, r_s, r_f)
    return assign_ca2(rewards, key, offset_length, r_s)


def ca1_steps(key: int, distribution_length: int) -> np.ndarray:
    """The key and adjacent-key actions of CA_1: k, k-1, ..., k-D+1, stopping at 0."""
    return np.arange(max(0, key - distribution_length + 1), key + 1)


def ca2_steps(rewards, key: int, offset_length: int | None = None, r_s: float = R_SUCCESS) -> np.ndarray:
    """The key and adjacent-key actions of CA_2: k up to the first success at or after k
    (the key action alone when it is itself a success step), at most O of them."""
    after = np.flatnonzero(np.asarray(rewards)[key:] == r_s)
    stop = key + int(after[0]) if len(after) else key
    if offset_length is not None:
        stop = min(stop, key + offset_length)
    return np.arange(key, max(stop, key + 1))
