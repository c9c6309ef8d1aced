"""The formulas of `kaoffline.credit.core` over many episodes at once: (E, T, ...) arrays.

Episodes share one length T (Fetch: 50). A missing key action is -1. Equal to the
single-episode reference functions (tests/credit).
"""

from __future__ import annotations

import numpy as np

from kaoffline.credit.core import R_FAILURE, R_SUCCESS


def differential_tables(tables: np.ndarray) -> np.ndarray:
    """eq. 1 for (E, T, p) tables, in table layout (see `core.differential_table`)."""
    d = np.zeros(tables.shape, dtype=np.result_type(tables.dtype, np.float32))
    np.subtract(tables[:, 1:, :-1], tables[:, :-1, 1:], out=d[:, 1:, :-1])
    return d


def _by_reward_index(d_out: np.ndarray, t_len: int, p: int) -> np.ndarray:
    """A writable (n, T, p) view into `d_out` (n, (T + p) * T), filled with -inf, such that
    view[e, t, j] lands at [e, i = t + j, t' = T - 1 - t] of `d_out` read as (n, T + p, T): dP laid
    out by reward index with the inputs latest first, so argmax's first maximum is the latest t.
    Places never written (input t does not predict index i) stay -inf."""
    s = d_out.itemsize
    return np.lib.stride_tricks.as_strided(
        d_out[:, t_len - 1 :], (len(d_out), t_len, p), (d_out.strides[0], (t_len - 1) * s, t_len * s)
    )


def key_action_candidates_batch(tables: np.ndarray, rewards01: np.ndarray, chunk: int = 128) -> np.ndarray:
    """(E, T) candidate input t for every reward index i; -1 where r01_i != 1 (Fig. 6).

    eq. 1 is written straight into the reward-index layout (no gather), `chunk` episodes at a
    time so the working set stays in cache."""
    e, t_len, p = tables.shape
    dtype = np.result_type(tables.dtype, np.float32)
    cand = np.empty((e, t_len), dtype=np.int64)
    for lo in range(0, e, chunk):
        tab = tables[lo : lo + chunk]
        by_i = np.full((len(tab), (t_len + p) * t_len), -np.inf, dtype)
        d = _by_reward_index(by_i, t_len, p)
        d[:, 0] = 0  # dP = 0 where P_{t-1, i} does not exist
        d[:, 1:, -1] = 0
        np.subtract(tab[:, 1:, :-1], tab[:, :-1, 1:], out=d[:, 1:, :-1])
        latest_first = by_i.reshape(len(tab), t_len + p, t_len)[:, :t_len]
        cand[lo : lo + chunk] = t_len - 1 - np.argmax(latest_first, axis=2)  # ties: the later t
    return np.where(rewards01 == 1, cand, -1)


def detect_key_actions(tables: np.ndarray, rewards01: np.ndarray, min_nominations: int = 2) -> np.ndarray:
    """(E,) key action per episode (most nominated, ties later), -1 below `min_nominations`."""
    cand = key_action_candidates_batch(tables, rewards01)
    e, t_len = cand.shape
    hit = cand >= 0
    rows = np.broadcast_to(np.arange(e)[:, None], cand.shape)[hit]
    counts = np.bincount(rows * t_len + cand[hit], minlength=e * t_len).reshape(e, t_len)
    key = t_len - 1 - np.argmax(counts[:, ::-1], axis=1)
    return np.where(counts[np.arange(e), key] >= min_nominations, key, -1)


def assign_ca1_batch(
    rewards: np.ndarray, keys: np.ndarray, distribution_length: int, r_s: float = R_SUCCESS, r_f: float = R_FAILURE
) -> tuple[np.ndarray, np.ndarray]:
    """eq. 2 for (E, T) rewards and (E,) keys: (rewards', credited mask). Key -1: unchanged."""
    t = np.arange(rewards.shape[1])[None, :]
    i = keys[:, None] - t  # 0 at the key, 1 the step before, ...
    credited = (keys[:, None] >= 0) & (i >= 0) & (i < distribution_length)
    value = r_s + ((r_f - r_s) / distribution_length) * i
    out = np.where(credited & (rewards != r_s), value, rewards).astype(np.float32)
    return out, credited


def assign_ca2_batch(
    rewards: np.ndarray, keys: np.ndarray, offset_length: int | None = None, r_s: float = R_SUCCESS
) -> tuple[np.ndarray, np.ndarray]:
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
