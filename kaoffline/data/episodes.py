"""Frames (N, ...) with `episode_index` <-> episodes, in memory."""

from __future__ import annotations

import numpy as np

from kaoffline.data.schema import DataError


def frames_to_episodes(frames: dict[str, np.ndarray], keys) -> list[dict[str, np.ndarray]]:
    """Frames (N, ...) sorted by `episode_index` -> one dict of the arrays `keys` per episode."""
    ep = frames["episode_index"]
    if len(ep) and (np.diff(ep) < 0).any():
        raise DataError(
            f"frames: episode_index decreases at row {int(np.argmax(np.diff(ep) < 0)) + 1}; expected frames "
            f"sorted by episode (as read_frames returns them)"
        )
    bounds = np.flatnonzero(np.diff(ep)) + 1
    idx = np.split(np.arange(len(ep)), bounds)
    return [{k: frames[k][i] for k in keys} for i in idx]


def episodes_array(frames: dict[str, np.ndarray], where: str = "dataset") -> dict[str, np.ndarray]:
    """Frames (N, ...) sorted by episode -> (E, T, ...) arrays; every episode must have one length."""
    counts = np.bincount(frames["episode_index"] - frames["episode_index"].min())
    counts = counts[counts > 0]
    if len(set(counts.tolist())) != 1:
        raise DataError(f"{where}: episodes have different lengths {sorted(set(counts.tolist()))}; expected one length")
    t_len = int(counts[0])
    return {k: v.reshape(len(v) // t_len, t_len, *v.shape[1:]) for k, v in frames.items()}


def stack_episodes(episodes: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The inverse of `frames_to_episodes`: frames (N, ...) with `episode_index` 0..E-1."""
    frames = {k: np.concatenate([e[k] for e in episodes]) for k in episodes[0]}
    frames["episode_index"] = np.repeat(np.arange(len(episodes)), [len(next(iter(e.values()))) for e in episodes])
    return frames
