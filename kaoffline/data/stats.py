"""Feature statistics as LeRobot 0.6 computes them, restated in numpy (no torch import).

Per episode: min, max, mean, std, count and the quantiles q01..q99 (`compute_episode_stats`);
over episodes: LeRobot's `aggregate_feature_stats`. `tests/data` checks both against LeRobot's own.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from kaoffline.data.arrow import to_numpy

QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
STAT_NAMES = ("min", "max", "mean", "std", "count", *(f"q{int(q * 100):02d}" for q in QUANTILES))


def episode_stats(values: np.ndarray) -> dict[str, np.ndarray]:
    """LeRobot-style stats per episode for values (E, T, D): each (E, D), count (E, 1)."""
    v = np.sort(values.astype(np.float64), axis=1)
    t_len = v.shape[1]
    stats = {
        "min": v[:, 0],
        "max": v[:, -1],
        "mean": v.mean(axis=1),
        "std": v.std(axis=1),
        "count": np.full((len(v), 1), t_len, dtype=np.int64),
    }
    for q in QUANTILES:  # numpy's default ("linear") quantile, on the sorted values
        pos = q * (t_len - 1)
        lo = int(np.floor(pos))
        hi = min(lo + 1, t_len - 1)
        stats[f"q{int(q * 100):02d}"] = v[:, lo] + (v[:, hi] - v[:, lo]) * (pos - lo)
    return stats


def per_episode_stats(values: np.ndarray, lengths: list[int]) -> dict[str, np.ndarray]:
    """Stats of each episode of frames (N, ...) cut at `lengths`: each (E, D), count (E, 1)."""
    values = values.reshape(len(values), -1)
    if len(set(lengths)) == 1:  # one batched sort instead of one per episode
        return episode_stats(values.reshape(len(lengths), lengths[0], -1))
    parts = np.split(values, np.cumsum(lengths)[:-1])
    rows = [episode_stats(p[None]) for p in parts]
    return {k: np.concatenate([r[k] for r in rows]) for k in rows[0]}


def aggregate_rows(per_ep: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """LeRobot 0.6's `aggregate_feature_stats` over stacked stats (N, ...): count-weighted mean,
    pooled variance, min, max, count-weighted quantiles."""
    counts = per_ep["count"].astype(np.float64)
    total = counts.sum(axis=0)
    means = per_ep["mean"]
    w = counts.reshape(counts.shape + (1,) * (means.ndim - counts.ndim))
    mean = (means * w).sum(axis=0) / total
    var = ((per_ep["std"] ** 2 + (means - mean) ** 2) * w).sum(axis=0) / total
    out = {
        "min": per_ep["min"].min(axis=0),
        "max": per_ep["max"].max(axis=0),
        "mean": mean,
        "std": np.sqrt(var),
        "count": per_ep["count"].sum(axis=0),
    }
    for q in (k for k in per_ep if k.startswith("q") and k[1:].isdigit()):
        out[q] = (per_ep[q] * w).sum(axis=0) / total
    return out


def aggregate_feature(rows: list[dict]) -> dict[str, np.ndarray]:
    """`aggregate_rows` over a list of one feature's stats dicts."""
    return aggregate_rows({k: np.stack([r[k] for r in rows]) for k in rows[0]})


def aggregate(stats_list: list[dict]) -> dict:
    """Dataset stats {feature: stats} of several parts, aggregated feature by feature."""
    return {k: aggregate_feature([s[k] for s in stats_list]) for k in stats_list[0]}


def stats_from_episode_index(table: pa.Table, features: dict) -> dict:
    """Dataset stats re-aggregated from the per-episode stats of the episode index."""
    out = {}
    for key in features:
        per_ep = {}
        for stat in STAT_NAMES:
            col = table[f"stats/{key}/{stat}"].combine_chunks()
            per_ep[stat] = to_numpy(col.flatten()).reshape(len(col), -1)
            if features[key]["dtype"] == "video" and stat != "count":  # per channel, (C, 1, 1) as LeRobot's
                per_ep[stat] = per_ep[stat].reshape(len(col), -1, 1, 1)
        out[key] = aggregate_rows(per_ep)
    return out


def serialise(stats: dict) -> dict:
    """Stats as JSON-ready nested lists (stats.json)."""
    return {k: {s: np.asarray(v).tolist() for s, v in d.items()} for k, d in stats.items()}
