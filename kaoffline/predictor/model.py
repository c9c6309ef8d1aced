"""The rewards-prediction model (section III-B-1, IV-A): (s_t, g, a_t) -> p future rewards.

An MLP of 4 layers of 64 tanh units with inputs normalised by statistics saved alongside the
weights. The paper leaves the output activation open (its Fig. 5 values lie in [-1, 1]); here the
outputs are logits and P = sigmoid(logit), so that P is a probability of success at each future
step and the key-action differential (eq. 1) compares probabilities.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn


@dataclass
class PredictorConfig:
    obs_dim: int = 25
    goal_dim: int = 3
    action_dim: int = 4
    horizon: int = 50  # p, the prediction length (the paper: 50 = episode length)
    hidden: int = 64
    layers: int = 4
    env_id: str = ""

    @property
    def input_dim(self) -> int:
        return self.obs_dim + self.goal_dim + self.action_dim


class RewardPredictor(nn.Module):
    def __init__(self, cfg: PredictorConfig):
        super().__init__()
        self.cfg = cfg
        dims = [cfg.input_dim] + [cfg.hidden] * cfg.layers
        blocks: list[nn.Module] = []
        for a, b in zip(dims[:-1], dims[1:]):
            blocks += [nn.Linear(a, b), nn.Tanh()]
        self.body = nn.Sequential(*blocks, nn.Linear(cfg.hidden, cfg.horizon))
        self.register_buffer("in_mean", torch.zeros(cfg.input_dim))
        self.register_buffer("in_std", torch.ones(cfg.input_dim))

    def set_normaliser(self, mean: np.ndarray, std: np.ndarray) -> None:
        self.in_mean.copy_(torch.as_tensor(mean, dtype=torch.float32))
        self.in_std.copy_(torch.as_tensor(np.maximum(std, 1e-2), dtype=torch.float32))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Logits (..., horizon) for raw inputs (..., input_dim) = concat(s_t, g, a_t)."""
        return self.body((x - self.in_mean) / self.in_std)

    @torch.inference_mode()
    def predict_table(self, inputs: np.ndarray, batch: int = 1024) -> np.ndarray:
        """P[..., t, j] = sigmoid(logit): the predicted-reward table rows for every input.

        The same operations as `forward`, `batch` rows at a time so that activations stay in
        cache, with tanh and sigmoid in place: bitwise equal to `forward`, ~2x faster on 1e5 rows."""
        x = torch.as_tensor(np.asarray(inputs, dtype=np.float32))
        flat = x.reshape(-1, x.shape[-1])
        linears = [m for m in self.body if isinstance(m, nn.Linear)]
        weights = [(m.weight.T, m.bias) for m in linears]
        out = torch.empty(len(flat), self.cfg.horizon)
        for lo in range(0, len(flat), batch):
            h = (flat[lo : lo + batch] - self.in_mean) / self.in_std
            for w, b in weights[:-1]:
                h = torch.addmm(b, h, w).tanh_()
            torch.addmm(weights[-1][1], h, weights[-1][0], out=out[lo : lo + batch])
        return out.sigmoid_().reshape(*x.shape[:-1], self.cfg.horizon).numpy()


def model_inputs(state: np.ndarray, goal: np.ndarray, action: np.ndarray) -> np.ndarray:
    """concat(s_t, g, a_t), float32, over any leading dimensions."""
    return np.concatenate([state, goal, action], axis=-1).astype(np.float32)


def save_predictor(model: RewardPredictor, out: Path, extra: dict | None = None) -> None:
    from safetensors.torch import save_file

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    save_file({k: v.contiguous() for k, v in model.state_dict().items()}, str(out / "model.safetensors"))
    (out / "config.json").write_text(json.dumps({**asdict(model.cfg), **(extra or {})}, indent=2) + "\n")


def load_predictor(path: Path) -> RewardPredictor:
    """A predictor folder from `save_predictor`, checked: config.json's fields have their types,
    model.safetensors holds exactly the tensors of the model config.json describes, finite."""
    from kaoffline.data.schema import DataError
    from kaoffline.data.validate import field, read_json, read_safetensors

    path = Path(path)
    where = path / "config.json"
    raw = read_json(where, dict, missing="expected a predictor folder from `ka train predictor`")
    fields = PredictorConfig.__dataclass_fields__
    for name, f in fields.items():  # a field may be absent (its default), never of another type
        kind = type(f.default)
        if kind in (int, float, str, bool):
            sizes = ("obs_dim", "goal_dim", "action_dim", "horizon", "hidden", "layers")
            field(raw, name, kind, where, optional=True, minimum=1 if name in sizes else None)
    model = RewardPredictor(PredictorConfig(**{k: v for k, v in raw.items() if k in fields}))
    expected = {k: (tuple(v.shape), str(v.dtype).removeprefix("torch.")) for k, v in model.state_dict().items()}
    tensors = read_safetensors(
        path / "model.safetensors", expected, finite=True, source=f"the model {where.name} describes"
    )
    if not (tensors["in_std"] > 0).all():
        raise DataError(
            f"{path / 'model.safetensors'}: tensor 'in_std' holds {tensors['in_std'].min()}, expected "
            f"positive input scales"
        )
    model.load_state_dict({k: torch.from_numpy(v) for k, v in tensors.items()})
    model.eval()
    return model
