"""Running mean / std normaliser of the reference DDPG+HER (baselines `her/normalizer.py`)."""

from __future__ import annotations

import numpy as np

from kaoffline.policies.trained import normalise


class Normalizer:
    """Statistics over every value seen; std = sqrt(max(eps^2, E[x^2] - E[x]^2)) (eps = 0.01).

    `update` takes raw values already clipped to +-clip_obs (the reference clips before both
    updating and normalising); `normalize` clips, standardises and clips to +-clip_norm.
    """

    def __init__(self, size: int, eps: float = 0.01, clip_obs: float = 200.0, clip_norm: float = 5.0):
        self.size, self.eps, self.clip_obs, self.clip_norm = size, eps, clip_obs, clip_norm
        self.sum = np.zeros(size, np.float64)
        self.sumsq = np.zeros(size, np.float64)
        self.count = 0
        self.mean = np.zeros(size, np.float32)
        self.std = np.ones(size, np.float32)

    def update(self, x: np.ndarray) -> None:
        x = np.clip(np.asarray(x, np.float64).reshape(-1, self.size), -self.clip_obs, self.clip_obs)
        self.sum += x.sum(axis=0)
        self.sumsq += np.square(x).sum(axis=0)
        self.count += len(x)
        mean = self.sum / self.count
        self.mean = mean.astype(np.float32)
        self.std = np.sqrt(np.maximum(self.eps**2, self.sumsq / self.count - np.square(mean))).astype(np.float32)

    def normalize(self, x: np.ndarray) -> np.ndarray:
        return normalise(x, self.mean, self.std, self.clip_obs, self.clip_norm).astype(np.float32)

    def state_dict(self) -> dict[str, np.ndarray]:
        return {
            "sum": self.sum.copy(),
            "sumsq": self.sumsq.copy(),
            "count": np.array([self.count], np.int64),
            "mean": self.mean.copy(),
            "std": self.std.copy(),
        }

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        self.sum, self.sumsq = state["sum"].astype(np.float64), state["sumsq"].astype(np.float64)
        self.count = int(state["count"][0])
        self.mean, self.std = state["mean"].astype(np.float32), state["std"].astype(np.float32)
