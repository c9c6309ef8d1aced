"""The formulas of `kaoffline.credit.core` over many episodes at once: (E, T, ...) arrays.

Episodes share one length T (Fetch: 50). A missing key action is -1. Equal to the
single-episode reference functions (tests/credit).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from kaoffline.credit.core import R_FAILURE, R_SUCCESS


def differential_tables(tables: np.ndarray) -> np.ndarray:
    """eq. 1 for (E, T, p) tables, in table layout (see `core.differential_table`)."""
    d = np.zeros(tables.shape, dtype=np.result_type(tables.dtype, np.float32))
    np.subtract(tables[:, 1:, :-1], tables[:, :-1, 1:], out=d[:, 1:, :-1])
    return d


@lru_cache(maxsize=8)
def _by_reward_index(t_len: int, p: int) -> np.ndarray:
    """Flat indices into a (T * p + 1)-long row that lay dP out as [i, t'] with t = T-1-t'
    (inputs latest first, so argmax's first maximum is the latest t); T*p points at -inf, used
    where input t does not predict reward index i (i < t or i - t >= p)."""
    i = np.arange(t_len)[:, None]
    t = t_len - 1 - np.arange(t_len)[None, :]
    j = i - t
    return np.where((j >= 0) & (j < p), t * p + j, t_len * p)


def key_action_candidates_batch(tables: np.ndarray, rewards01: np.ndarray) -> np.ndarray:
    """(E, T) candidate input t for every reward index i; -1 where r01_i != 1 (Fig. 6)."""
    d = differential_tables(tables)
    e, t_len, p = d.shape
    flat = np.concatenate([d.reshape(e, t_len * p), np.full((e, 1), -np.inf, d.dtype)], axis=1)
    by_i = flat[:, _by_reward_index(t_len, p)]                    # (E, i, t latest first)
    cand = t_len - 1 - np.argmax(by_i, axis=2)                     # ties: the later t
    return np.where(rewards01 == 1, cand, -1)


def detect_key_actions(tables: np.ndarray, rewards01: np.ndarray, min_nominations: int = 2) -> np.ndarray:
    """(E,) key action per episode (most nominated, ties later), -1 below `min_nominations`."""
    cand = key_action_candidates_batch(tables, rewards01)
    e, t_len = cand.shape
    rows = np.broadcast_to(np.arange(e)[:, None], cand.shape)
    counts = np.zeros((e, t_len), dtype=np.int64)
    hit = cand >= 0
    np.add.at(counts, (rows[hit], cand[hit]), 1)
    key = t_len - 1 - np.argmax(counts[:, ::-1], axis=1)
    return np.where(counts[np.arange(e), key] >= min_nominations, key, -1)


def assign_ca1_batch(rewards: np.ndarray, keys: np.ndarray, distribution_length: int,
                     r_s: float = R_SUCCESS, r_f: float = R_FAILURE) -> tuple[np.ndarray, np.ndarray]:
    """eq. 2 for (E, T) rewards and (E,) keys: (rewards', credited mask). Key -1: unchanged."""
    t = np.arange(rewards.shape[1])[None, :]
    i = keys[:, None] - t                                   # 0 at the key, 1 the step before, ...
    credited = (keys[:, None] >= 0) & (i >= 0) & (i < distribution_length)
    value = r_s + ((r_f - r_s) / distribution_length) * i
    out = np.where(credited & (rewards != r_s), value, rewards).astype(np.float32)
    return out, credited


def assign_ca2_batch(rewards: np.ndarray, keys: np.ndarray, offset_length: int | None = None,
                     r_s: float = R_SUCCESS) -> tuple[np.ndarray, np.ndarray]:
    """Fig. 8 for (E, T) rewards and (E,) keys: (rewards', credited mask). Key -1: unchanged."""
    t_len = rewards.shape[1]
    t = np.arange(t_len)[None, :]
    k = keys[:, None]
    success_after = (rewards == r_s) & (t >= k)
    first = np.where(success_after.any(axis=1), np.argmax(success_after, axis=1), -1)[:, None]
    stop = np.where(first >= 0, first, k)
    if offset_length is not None:
        stop = np.minimum(stop, k + offset_length)
    span = (k >= 0) & (t >= k) & (t < stop)
    credited = span | ((k >= 0) & (t == k))
    out = np.where(span, np.float32(r_s), rewards).astype(np.float32)
    return out, credited
