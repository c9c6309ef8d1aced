"""Annotation speed and key-action accuracy, each a figure measured in this run.

    .venv/bin/python bench/annotate.py [--episodes 2000] [--accuracy-episodes 600]

1. The core (predictor inference + differential table + key action + CA_1) on one thread:
   batched over all episodes against a per-episode Python loop over the same episodes.
2. `annotate_dataset` end to end (reading and writing) on a collected FetchSlide dataset.
3. Key-action accuracy: a predictor trained on scripted FetchSlide episodes collected here; the
   share of successful episodes whose key action lies within +-1 step of the last contact.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def core_speed(n: int) -> tuple[float, float]:
    import torch

    from kaoffline.credit import assign_ca1, assign_ca1_batch, converted_rewards, detect_key_action, detect_key_actions
    from kaoffline.predictor import PredictorConfig, RewardPredictor

    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    model = RewardPredictor(PredictorConfig(horizon=50)).eval()
    x = rng.random((n, 50, 32), dtype=np.float32)
    first = rng.integers(10, 70, n)
    rewards = np.where(np.arange(50)[None] >= first[:, None], 0.0, -1.0).astype(np.float32)
    t = time.perf_counter()
    tables = model.predict_table(x)
    keys = detect_key_actions(tables, converted_rewards(rewards))
    assign_ca1_batch(rewards, keys, 5)
    t_batched = time.perf_counter() - t
    m = min(n, 500)
    t = time.perf_counter()
    for e in range(m):
        table = model.predict_table(x[e])
        k = detect_key_action(table, converted_rewards(rewards[e]))
        if k is not None:
            assign_ca1(rewards[e], k, 5)
    t_loop = (time.perf_counter() - t) * n / m
    return n / t_batched, n / t_loop


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--episodes", type=int, default=2000)
    p.add_argument("--accuracy-episodes", type=int, default=600)
    p.add_argument("--epochs", type=int, default=10)
    args = p.parse_args()
    import logging

    logging.getLogger("lerobot.utils.import_utils").setLevel(logging.ERROR)
    from kaoffline.annotate import AnnotateConfig, annotate_dataset
    from kaoffline.collect import CollectConfig, collect
    from kaoffline.predictor.run import train_predictor
    from kaoffline.predictor.train import TrainConfig

    batched, loop = core_speed(args.episodes)
    print(f"core, one thread, {args.episodes} episodes (T = p = 50): batched {batched:8.0f} episodes/s, "
          f"per-episode loop {loop:6.0f} episodes/s -> {batched / loop:.1f}x")
    tmp = Path(tempfile.mkdtemp(prefix="kaoffline-bench-annotate-"))
    try:
        collect(CollectConfig(env_id="FetchSlide-v4", out=str(tmp / "slide"), episodes=args.accuracy_episodes,
                              policy="scripted", noise_std=0.1, seed=5, workers=2), progress=False)
        train_predictor([str(tmp / "slide")], str(tmp / "pred"), TrainConfig(epochs=args.epochs, lr=1e-3, seed=0))
        t = time.perf_counter()
        r = annotate_dataset(str(tmp / "slide"), str(tmp / "pred"), str(tmp / "ann"), AnnotateConfig(strategy="zone"))
        t_e2e = time.perf_counter() - t
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"annotate_dataset end to end (read, predict, detect, assign, write), {r['episodes']} episodes: "
          f"{r['episodes'] / t_e2e:6.0f} episodes/s (predictor load included)")
    for v in ("orig", "final"):
        acc = r[v]["key_action_accuracy"]
        print(f"key-action accuracy, {v:5s} goal: {acc['within_tolerance']}/{acc['episodes']} successful episodes "
              f"within +-1 step of the last contact = {acc['accuracy']:.1%}; inside the contact span "
              f"{acc['span_accuracy']:.1%}")
    print(f"  (predictor: {args.accuracy_episodes} scripted FetchSlide episodes, noise 0.1, {args.epochs} epochs, "
          "lr 1e-3, batch 128, hindsight on; the paper's lr 1e-4 needs more epochs)")


if __name__ == "__main__":
    main()
