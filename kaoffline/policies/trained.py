"""A trained DDPG+HER actor as a behaviour policy: the checkpoint format and a numpy forward.

A policy checkpoint is a folder with `policy.safetensors` (actor weights `actor.{i}.weight/bias`
and the input normaliser `o_mean, o_std, g_mean, g_std`) and `config.json` (env id, clip
ranges, noise). `kaoffline.rl` writes it; this module only reads it, so loading a policy needs
neither torch nor the trainer.
"""

from __future__ import annotations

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

    def __init__(
        self,
        tensors: dict[str, np.ndarray],
        config: dict,
        name: str = "trained",
        noise_std: float = 0.0,
        random_eps: float = 0.0,
    ):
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
        x = np.concatenate(
            [
                normalise(o, self.o_mean, self.o_std, self.clip_obs, self.clip_norm),
                normalise(g, self.g_mean, self.g_std, self.clip_obs, self.clip_norm),
            ],
            axis=-1,
        )
        # one (1, k) @ (k, m) product per row: BLAS picks its kernel, and so the order of the sums,
        # by the number of rows, so a batched product would round a row differently beside other
        # rows; row by row, an episode's actions do not depend on how many envs share the call
        x = x.astype(np.float32)[:, None, :]
        for w, b in zip(self.weights[:-1], self.biases[:-1]):
            x = np.maximum(x @ w + b, 0.0)
        return (self.max_u * np.tanh(x @ self.weights[-1] + self.biases[-1]))[:, 0].astype(np.float32)

    def explore(self, u: np.ndarray, rngs: list[np.random.Generator]) -> np.ndarray:
        """The reference exploration: pi + N(0, noise_std) clipped, or with probability random_eps a
        uniform action. One generator per episode, so episodes do not depend on their batch-mates."""
        out = u.copy()
        for i, rng in enumerate(rngs):
            noisy = np.clip(
                u[i] + self.noise_std * self.max_u * rng.standard_normal(u.shape[1]), -self.max_u, self.max_u
            )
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
        # a checkpoint is written whole (atomic_dir): one without its weights is damaged, never passed over
        if candidate != path and candidate.is_dir():
            raise PolicyError(
                f"{candidate}: no {POLICY_WEIGHTS} (a damaged checkpoint; expected the policy weights "
                f"beside its config.json)"
            )
    raise PolicyError(
        f"{path}: no {POLICY_WEIGHTS} here or under checkpoints/best (expected a `ka train policy` run "
        f"directory or checkpoint)"
    )


# config.json's fields the policy reads or that fix its shapes, where present
CONFIG_FIELDS = {
    "env_id": str,
    "obs_dim": int,
    "goal_dim": int,
    "action_dim": int,
    "hidden": int,
    "layers": int,
    "max_u": float,
    "clip_obs": float,
    "clip_norm": float,
}


def read_policy(path: str | Path, env_id: str | None = None) -> TrainedPolicy:
    """The policy of a checkpoint folder (or a run directory's best), checked: config.json's
    fields have their types, policy.safetensors holds the actor layers `actor.{i}.weight/bias`
    chained (obs + goal) -> ... -> action with the sizes config.json gives, and the normaliser;
    every tensor finite, the scales positive."""
    from kaoffline.data.schema import DataError
    from kaoffline.data.validate import read_json, read_safetensors

    ckpt = policy_checkpoint(path)
    where, weights = ckpt / POLICY_CONFIG, ckpt / POLICY_WEIGHTS
    config = read_json(where, dict, optional=CONFIG_FIELDS, missing="a policy checkpoint holds one beside its weights")
    for key in ("max_u", "clip_obs", "clip_norm"):
        if key in config and not config[key] > 0:
            raise DataError(f"{where}: field {key!r} is {config[key]}, expected a positive number")
    if env_id is not None and config.get("env_id") != env_id:
        raise PolicyError(f"{where}: env_id {config.get('env_id')!r}, but the env is {env_id!r}")
    tensors = read_safetensors(weights, finite=True)
    check_policy_tensors(tensors, config, weights)
    return TrainedPolicy(tensors, config, name=str(ckpt))


def check_policy_tensors(tensors: dict[str, np.ndarray], config: dict, where: Path) -> None:
    """The actor's layers chain, and their sizes are those config.json gives (where it gives them)."""
    from kaoffline.data.schema import DataError

    n_layers = sum(1 for k in tensors if k.startswith("actor.") and k.endswith(".weight"))
    dims = {k: config.get(k) for k in ("obs_dim", "goal_dim", "action_dim", "hidden")}
    norm = {"o_mean": "obs_dim", "o_std": "obs_dim", "g_mean": "goal_dim", "g_std": "goal_dim"}
    for name, dim in norm.items():
        if name not in tensors:
            raise DataError(f"{where}: no tensor {name!r} (expected the input normaliser o_mean, o_std, g_mean, g_std)")
        if tensors[name].ndim != 1 or (dims[dim] is not None and len(tensors[name]) != dims[dim]):
            raise DataError(
                f"{where}: tensor {name!r} has shape {tensors[name].shape}, expected "
                f"({dims[dim] if dims[dim] is not None else 'n'},)"
            )
    if tensors["o_mean"].shape != tensors["o_std"].shape or tensors["g_mean"].shape != tensors["g_std"].shape:
        raise DataError(f"{where}: tensors 'o_mean'/'o_std' or 'g_mean'/'g_std' differ in shape")
    for name in ("o_std", "g_std"):
        if not (tensors[name] > 0).all():
            raise DataError(f"{where}: tensor {name!r} holds {tensors[name].min()}, expected positive scales")
    if n_layers < 1:
        raise DataError(f"{where}: no tensor 'actor.0.weight' (expected the actor's layers actor.{{i}}.weight/bias)")
    if config.get("layers") is not None and n_layers != config["layers"] + 1:
        raise DataError(
            f"{where}: holds {n_layers} actor layers, config.json layers {config['layers']} gives "
            f"{config['layers'] + 1}"
        )
    width = len(tensors["o_mean"]) + len(tensors["g_mean"])
    for i in range(n_layers):
        w, b = f"actor.{i}.weight", f"actor.{i}.bias"
        for name in (w, b):
            if name not in tensors:
                raise DataError(f"{where}: no tensor {name!r} (expected actor.0..{n_layers - 1}.weight and .bias)")
        out = dims["action_dim"] if i == n_layers - 1 else dims["hidden"]
        want = (out if out is not None else tensors[w].shape[0] if tensors[w].ndim == 2 else "n", width)
        if tensors[w].shape != want:
            raise DataError(
                f"{where}: tensor {w!r} has shape {tensors[w].shape}, expected {want} "
                f"({'obs + goal inputs' if i == 0 else f'after layer {i - 1}'})"
            )
        if tensors[b].shape != (want[0],):
            raise DataError(f"{where}: tensor {b!r} has shape {tensors[b].shape}, expected ({want[0]},)")
        width = want[0]
