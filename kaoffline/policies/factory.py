"""`make_policy`: a policy by name (`random`, the scripted experts) or by checkpoint path.

The one module that knows every kind of policy, so the kinds themselves import only `base`.
"""

from __future__ import annotations

from pathlib import Path

from kaoffline.policies.base import ExplorationWrapper, Policy, PolicyError, RandomPolicy
from kaoffline.policies.scripted import scripted_policy
from kaoffline.policies.trained import read_policy


def load_policy(path: str | Path, env_id: str) -> Policy:
    """A trained policy from a `ka train policy` run directory (its best checkpoint) or checkpoint folder."""
    path = Path(path)
    if not path.exists():
        raise PolicyError(f"{path}: no such policy checkpoint (expected random, scripted or a checkpoint folder)")
    return read_policy(path, env_id)


def make_policy(spec: str, env_id: str, noise_std: float = 0.0, random_eps: float = 0.0) -> Policy:
    """`random`, `scripted` (the env's expert), `scripted-strike` (FetchSlide: one hit),
    `scripted-random-strike` (FetchSlide: one hit of a strength drawn at the hit) or a
    checkpoint path, wrapped with exploration."""
    if spec == "random":
        base: Policy = RandomPolicy()
    elif spec.startswith("scripted"):
        base = scripted_policy(env_id, spec)
    else:
        base = load_policy(spec, env_id)
    if noise_std or random_eps:
        return ExplorationWrapper(base, noise_std=noise_std, random_eps=random_eps)
    return base
