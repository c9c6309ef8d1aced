"""Offline training of the rewards-prediction model on collected episodes.

Labels follow Fig. 4 (`kaoffline.credit.reward_labels`). Hindsight relabelling (optional) adds a
copy of every episode with its goal replaced by the episode's final achieved goal and its rewards
recomputed, so that failed episodes teach what success looks like (as HER does for the policy).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from kaoffline.credit import converted_rewards, reward_labels
from kaoffline.data.episodes import episodes_array
from kaoffline.data.schema import DataError
from kaoffline.envs import compute_reward
from kaoffline.predictor.model import PredictorConfig, RewardPredictor, model_inputs

NEEDED = (
    "observation.state",
    "observation.desired_goal",
    "action",
    "next.observation.achieved_goal",
    "next.reward",
    "episode_index",
)


@dataclass
class TrainConfig:
    # metadata: the `ka train predictor` option of each field (kaoffline.settings)
    horizon: int = field(
        default=50, metadata={"help": "prediction length p (the paper: 50 = the episode length)", "min": 1}
    )
    epochs: int = field(default=20, metadata={"help": "training epochs", "min": 1})
    batch_size: int = field(
        default=128, metadata={"help": "examples per minibatch (the paper's section IV-A)", "min": 1}
    )
    lr: float = field(default=1e-4, metadata={"help": "Adam learning rate (the paper's section IV-A)", "above": 0})
    seed: int = field(default=0, metadata={"help": "random seed (weights, held-out split, minibatch order)", "min": 0})
    hindsight: bool = field(
        default=True,
        metadata={"help": "no hindsight relabelling of goals (no copy of each episode under its final achieved goal)"},
    )
    val_fraction: float = field(
        default=0.1, metadata={"help": "held-out share of episodes", "min": 0, "max": 1, "cli": False}
    )
    threshold: float = field(
        default=0.05, metadata={"help": "Fetch distance threshold, for the hindsight rewards", "cli": False}
    )


def episodes_by_index(frames: dict[str, np.ndarray], where: str = "dataset") -> dict[str, np.ndarray]:
    """Frames (N, ...) -> (E, T, ...) arrays; episodes must share one length."""
    for key in NEEDED:
        if key not in frames:
            raise DataError(f"{where}: missing field {key!r} (needed to train the predictor)")
    out = episodes_array(frames, where)
    rewards = np.unique(out["next.reward"])
    if not set(rewards.tolist()) <= {0.0, -1.0}:
        raise DataError(
            f"{where}: field 'next.reward' holds {rewards[:5].tolist()}..., expected the two values -1 and 0"
        )
    for key in ("observation.state", "observation.desired_goal", "action"):
        if not np.isfinite(out[key]).all():
            raise DataError(f"{where}: field {key!r} holds NaN or inf values")
    return out


def training_examples(ep: dict[str, np.ndarray], horizon: int, hindsight: bool, threshold: float = 0.05):
    """(inputs (N, in_dim), labels (N, horizon)) from (E, T, ...) episode arrays."""
    goals = [ep["observation.desired_goal"]]
    rewards = [ep["next.reward"][..., 0]]
    if hindsight:
        final = ep["next.observation.achieved_goal"][:, -1:, :]
        goals.append(np.broadcast_to(final, ep["observation.desired_goal"].shape))
        rewards.append(compute_reward(ep["next.observation.achieved_goal"], final, threshold))
    xs, ys = [], []
    for goal, reward in zip(goals, rewards):
        x = model_inputs(ep["observation.state"], goal, ep["action"])
        y = reward_labels(converted_rewards(reward), horizon)
        xs.append(x.reshape(-1, x.shape[-1]))
        ys.append(y.reshape(-1, horizon))
    return np.concatenate(xs), np.concatenate(ys)


def train_val_split(n_episodes: int, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    order = np.random.default_rng(seed).permutation(n_episodes)
    n_val = max(1, int(round(n_episodes * val_fraction))) if n_episodes > 1 else 0
    return np.sort(order[n_val:]), np.sort(order[:n_val])


def auroc(scores: np.ndarray, labels: np.ndarray) -> float:
    """Area under the ROC curve (Mann-Whitney U, ties averaged); NaN with one class only."""
    pos, neg = labels == 1, labels == 0
    if not pos.any() or not neg.any():
        return float("nan")
    _, inverse, counts = np.unique(scores, return_inverse=True, return_counts=True)
    ranks = (np.cumsum(counts) - (counts - 1) / 2.0)[inverse]  # 1-based ranks, ties averaged
    return float((ranks[pos].sum() - pos.sum() * (pos.sum() + 1) / 2) / (pos.sum() * neg.sum()))


def offset_metrics(model: RewardPredictor, x: np.ndarray, y: np.ndarray) -> dict[str, list[float]]:
    """Held-out Brier score and AUROC for every prediction offset j = 0..p-1."""
    p = model.predict_table(x)
    brier = ((p - y) ** 2).mean(axis=0)
    return {
        "brier": brier.tolist(),
        "auroc": [auroc(p[:, j], y[:, j]) for j in range(y.shape[1])],
        "positive_rate": y.mean(axis=0).tolist(),
    }


def fit(x_train, y_train, x_val, y_val, pcfg: PredictorConfig, tcfg: TrainConfig, progress=None):
    """Train with Adam + binary cross-entropy; returns the model and per-epoch losses."""
    torch.manual_seed(tcfg.seed)
    model = RewardPredictor(pcfg)
    model.set_normaliser(x_train.mean(axis=0), x_train.std(axis=0))
    opt = torch.optim.Adam(model.parameters(), lr=tcfg.lr)
    loss_fn = torch.nn.BCEWithLogitsLoss()
    xt, yt = torch.as_tensor(x_train), torch.as_tensor(y_train)
    xv, yv = torch.as_tensor(x_val), torch.as_tensor(y_val)
    gen = torch.Generator().manual_seed(tcfg.seed)
    history = {"epoch": [], "train_loss": [], "val_loss": []}
    for epoch in range(tcfg.epochs):
        model.train()
        perm = torch.randperm(len(xt), generator=gen)
        total, n = 0.0, 0
        for i in range(0, len(perm), tcfg.batch_size):
            idx = perm[i : i + tcfg.batch_size]
            loss = loss_fn(model(xt[idx]), yt[idx])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total, n = total + loss.item() * len(idx), n + len(idx)
        model.eval()
        with torch.no_grad():
            val = loss_fn(model(xv), yv).item() if len(xv) else float("nan")
        history["epoch"].append(epoch + 1)
        history["train_loss"].append(total / n)
        history["val_loss"].append(val)
        if progress is not None:
            progress(epoch + 1, total / n, val)
    return model, history
