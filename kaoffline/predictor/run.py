"""`ka train predictor`: datasets in, a predictor folder out (weights, config, metrics, loss curve).

from kaoffline.predictor.run import train_predictor
summary = train_predictor(["datasets/slide"], "runs/predictor", TrainConfig(epochs=20))
"""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict
from pathlib import Path

import numpy as np

from kaoffline.data.reader import dataset_fingerprint, read_frames, read_info, read_provenance
from kaoffline.data.schema import DataError
from kaoffline.predictor.model import PredictorConfig, save_predictor
from kaoffline.predictor.train import (
    NEEDED,
    TrainConfig,
    episodes_by_index,
    fit,
    offset_metrics,
    train_val_split,
    training_examples,
)


def load_training_episodes(datasets: list[str]) -> tuple[dict[str, np.ndarray], dict]:
    parts, meta = [], {}
    for root in map(Path, datasets):
        info = read_info(root)
        missing = [k for k in NEEDED if k not in info["features"] and k != "episode_index"]
        if missing:
            raise DataError(f"{root / 'meta/info.json'}: no field {missing[0]!r} (needed to train the predictor)")
        prov = read_provenance(root)
        frames = read_frames(root, columns=[k for k in NEEDED if k != "episode_index"])
        ep = episodes_by_index(frames, where=str(root))
        if parts and ep["observation.state"].shape[2] != parts[0]["observation.state"].shape[2]:
            raise DataError(
                f"{root}: field 'observation.state' has size {ep['observation.state'].shape[2]}, "
                f"the first dataset's has {parts[0]['observation.state'].shape[2]}"
            )
        if meta and prov.get("env_id") != meta["env_id"]:
            raise DataError(
                f"{root / 'meta/kaoffline.json'}: env_id {prov.get('env_id')!r} differs from the first dataset's {meta['env_id']!r}"
            )
        meta.setdefault("env_id", prov.get("env_id"))
        meta.setdefault("datasets", []).append(
            {"path": str(root), "episodes": info["total_episodes"], "fingerprint": dataset_fingerprint(root)}
        )
        parts.append(ep)
    episodes = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    return episodes, meta


def plot_losses(history: dict, path: Path) -> None:
    from kaoffline.plotting import pyplot

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(history["epoch"], history["train_loss"], label="train")
    ax.plot(history["epoch"], history["val_loss"], label="held-out")
    ax.set(xlabel="epoch", ylabel="binary cross-entropy", title="rewards-prediction loss")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def train_predictor(datasets: list[str], out: str, tcfg: TrainConfig, progress=None) -> dict:
    out_path = Path(out)
    if out_path.exists() and any(out_path.iterdir()):
        raise DataError(f"{out_path}: already exists; refusing to overwrite (choose another --out)")
    episodes, meta = load_training_episodes(datasets)
    train_idx, val_idx = train_val_split(len(episodes["action"]), tcfg.val_fraction, tcfg.seed)
    pick = lambda idx: {k: v[idx] for k, v in episodes.items()}  # noqa: E731
    x_train, y_train = training_examples(pick(train_idx), tcfg.horizon, tcfg.hindsight, tcfg.threshold)
    x_val, y_val = training_examples(pick(val_idx), tcfg.horizon, hindsight=False, threshold=tcfg.threshold)
    pcfg = PredictorConfig(obs_dim=x_train.shape[1] - 7, horizon=tcfg.horizon, env_id=meta["env_id"] or "")
    model, history = fit(x_train, y_train, x_val, y_val, pcfg, tcfg, progress)
    metrics = offset_metrics(model, x_val, y_val) if len(x_val) else {}
    tmp = out_path.with_name(f".{out_path.name}.partial")
    shutil.rmtree(tmp, ignore_errors=True)
    save_predictor(model, tmp, extra={"training": asdict(tcfg), "source": meta})
    (tmp / "metrics.json").write_text(
        json.dumps(
            {
                "history": history,
                "held_out": metrics,
                "train_examples": len(x_train),
                "held_out_episodes": len(val_idx),
            },
            indent=2,
        )
    )
    plot_losses(history, tmp / "loss.png")
    if out_path.exists():
        out_path.rmdir()
    tmp.rename(out_path)
    return {
        "out": str(out_path),
        "episodes": len(episodes["action"]),
        "train_examples": len(x_train),
        "held_out_episodes": len(val_idx),
        "final_val_loss": history["val_loss"][-1],
        "metrics": metrics,
    }
