"""A trained DDPG+HER actor as a behaviour policy: the checkpoint format and a numpy forward.

A policy checkpoint is a folder with `policy.safetensors` (actor weights `actor.{i}.weight/bias`
and the input normaliser `o_mean, o_std, g_mean, g_std`) and `config.json` (env id, clip
ranges, noise). `kaoffline.rl` writes it; this module only reads it, so loading a policy needs
neither torch nor the trainer.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from kaoffline.policies.base import PolicyError

POLICY_WEIGHTS = "policy.safetensors"
POLICY_CONFIG = "config.json"


def normalise(x: np.ndarray, mean: np.ndarray, std: np.ndarray, clip_obs: float, clip_norm: float) -> np.ndarray:
    """The reference DDPG+HER input path: clip raw values to +-clip_obs, standardise, clip to +-clip_norm."""
    return np.clip((np.clip(x, -clip_obs, clip_obs) - mean) / std, -clip_norm, clip_norm)


class TrainedPolicy:
    """pi(o, g): ReLU hidden layers, tanh output, in numpy; `act` adds the exploration of the run
    only when `noise_std` / `random_eps` are set (deterministic by default)."""

    def __init__(self, tensors: dict[str, np.ndarray], config: dict, name: str = "trained", noise_std: float = 0.0,
                 random_eps: float = 0.0):
        self.name = name
        self.config = config
        n_layers = sum(1 for k in tensors if k.startswith("actor.") and k.endswith(".weight"))
        self.weights = [tensors[f"actor.{i}.weight"].T.astype(np.float32) for i in range(n_layers)]
        self.biases = [tensors[f"actor.{i}.bias"].astype(np.float32) for i in range(n_layers)]
        self.o_mean, self.o_std = tensors["o_mean"], tensors["o_std"]
        self.g_mean, self.g_std = tensors["g_mean"], tensors["g_std"]
        self.clip_obs = float(config.get("clip_obs", 200.0))
        self.clip_norm = float(config.get("clip_norm", 5.0))
        self.max_u = float(config.get("max_u", 1.0))
        self.noise_std = noise_std
        self.random_eps = random_eps

    def actions(self, o: np.ndarray, g: np.ndarray) -> np.ndarray:
        """Deterministic actions (n, 4) for observations (n, d) and goals (n, 3)."""
        x = np.concatenate([normalise(o, self.o_mean, self.o_std, self.clip_obs, self.clip_norm),
                            normalise(g, self.g_mean, self.g_std, self.clip_obs, self.clip_norm)], axis=-1)
        x = x.astype(np.float32)
        for w, b in zip(self.weights[:-1], self.biases[:-1]):
            x = np.maximum(x @ w + b, 0.0)
        return (self.max_u * np.tanh(x @ self.weights[-1] + self.biases[-1])).astype(np.float32)

    def explore(self, u: np.ndarray, rngs: list[np.random.Generator]) -> np.ndarray:
        """The reference exploration: pi + N(0, noise_std) clipped, or with probability random_eps a
        uniform action. One generator per episode, so episodes do not depend on their batch-mates."""
        out = u.copy()
        for i, rng in enumerate(rngs):
            noisy = np.clip(u[i] + self.noise_std * self.max_u * rng.standard_normal(u.shape[1]), -self.max_u, self.max_u)
            uniform = rng.uniform(-self.max_u, self.max_u, u.shape[1])
            out[i] = uniform if rng.random() < self.random_eps else noisy
        return out.astype(np.float32)

    def act_batch(self, obs: list[dict], rngs: list[np.random.Generator]) -> np.ndarray:
        u = self.actions(np.stack([o["observation"] for o in obs]), np.stack([o["desired_goal"] for o in obs]))
        return self.explore(u, rngs) if (self.noise_std or self.random_eps) else u

    # the single-env Policy interface (ka collect --policy RUN_DIR)
    def reset(self) -> None:
        pass

    def act(self, obs: dict, rng: np.random.Generator) -> np.ndarray:
        return self.act_batch([obs], [rng])[0]


def policy_checkpoint(path: str | Path) -> Path:
    """The checkpoint folder for a run directory (its best policy) or a checkpoint folder itself."""
    path = Path(path)
    for candidate in (path, path / "checkpoints" / "best", path / "checkpoints" / "last"):
        if (candidate / POLICY_WEIGHTS).is_file():
            return candidate
    raise PolicyError(f"{path}: no {POLICY_WEIGHTS} here or under checkpoints/best (expected a `ka train policy` run "
                      f"directory or checkpoint)")


def read_policy(path: str | Path, env_id: str | None = None) -> TrainedPolicy:
    from safetensors.numpy import load_file

    ckpt = policy_checkpoint(path)
    config = json.loads((ckpt / POLICY_CONFIG).read_text())
    if env_id is not None and config.get("env_id") != env_id:
        raise PolicyError(f"{ckpt / POLICY_CONFIG}: env_id {config.get('env_id')!r}, but the env is {env_id!r}")
    return TrainedPolicy(load_file(str(ckpt / POLICY_WEIGHTS)), config, name=str(ckpt))
