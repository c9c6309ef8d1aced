"""The policy interface, the random policy, exploration noise, and the factory `make_policy`."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np


class PolicyError(ValueError):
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


def load_policy(path: str | Path, env_id: str) -> Policy:
    """A trained policy from a `ka train policy` run directory (its best checkpoint) or checkpoint folder."""
    from kaoffline.policies.trained import read_policy

    path = Path(path)
    if not path.exists():
        raise PolicyError(f"{path}: no such policy checkpoint (expected random, scripted or a checkpoint folder)")
    return read_policy(path, env_id)


def make_policy(spec: str, env_id: str, noise_std: float = 0.0, random_eps: float = 0.0) -> Policy:
    """`random`, `scripted` (the env's expert), `scripted-strike` (FetchSlide: one hit),
    `scripted-random-strike` (FetchSlide: one hit of a strength drawn at the hit) or a
    checkpoint path, wrapped with exploration."""
    from kaoffline.policies.scripted import scripted_policy

    if spec == "random":
        base: Policy = RandomPolicy()
    elif spec.startswith("scripted"):
        base = scripted_policy(env_id, spec)
    else:
        base = load_policy(spec, env_id)
    if noise_std or random_eps:
        return ExplorationWrapper(base, noise_std=noise_std, random_eps=random_eps)
    return base
