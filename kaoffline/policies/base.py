"""The policy interface, the random policy and exploration noise (the factory is `factory.make_policy`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from kaoffline.errors import KaError


class PolicyError(KaError, ValueError):
    """A policy that cannot be built (unknown name, missing checkpoint, wrong env)."""


class Policy(Protocol):
    name: str

    def reset(self) -> None: ...

    def act(self, obs: dict[str, np.ndarray], rng: np.random.Generator) -> np.ndarray: ...


class RandomPolicy:
    """Uniform actions in [-1, 1]^4."""

    name = "random"

    def reset(self) -> None:
        pass

    def act(self, obs, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(-1.0, 1.0, 4).astype(np.float32)


@dataclass
class ExplorationWrapper:
    """With probability `random_eps` a uniform action, else the policy's action + N(0, noise_std)."""

    policy: Policy
    noise_std: float = 0.0
    random_eps: float = 0.0

    @property
    def name(self) -> str:
        return self.policy.name

    def reset(self) -> None:
        self.policy.reset()

    def act(self, obs, rng: np.random.Generator) -> np.ndarray:
        action = self.policy.act(obs, rng)  # always called, so scripted phases stay consistent
        if self.random_eps and rng.random() < self.random_eps:
            return rng.uniform(-1.0, 1.0, 4).astype(np.float32)
        if self.noise_std:
            action = action + rng.normal(0.0, self.noise_std, 4)
        return np.clip(action, -1.0, 1.0).astype(np.float32)
