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


def core_speed(n: int) -> dict[str, float]:
    """Episodes/s of the core, batched and per-episode loop, in all and split into predictor
    inference and the credit part (differential table, key action, CA_1)."""
    import torch

    from kaoffline.credit import assign_ca1, assign_ca1_batch, converted_rewards, detect_key_action, detect_key_actions
    from kaoffline.predictor import PredictorConfig, RewardPredictor

    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    model = RewardPredictor(PredictorConfig(horizon=50)).eval()
    x = rng.random((n, 50, 32), dtype=np.float32)
    first = rng.integers(10, 70, n)
    rewards = np.where(np.arange(50)[None] >= first[:, None], 0.0, -1.0).astype(np.float32)
    best = {}
    for _ in range(3):  # best of three: the other core may be busy
        t0 = time.perf_counter()
        tables = model.predict_table(x)
        t1 = time.perf_counter()
        keys = detect_key_actions(tables, converted_rewards(rewards))
        assign_ca1_batch(rewards, keys, 5)
        t2 = time.perf_counter()
        m = min(n, 500)
        loop_tables = []
        t3 = time.perf_counter()
        for e in range(m):
            loop_tables.append(model.predict_table(x[e]))
        t4 = time.perf_counter()
        for e in range(m):
            k = detect_key_action(loop_tables[e], converted_rewards(rewards[e]))
            if k is not None:
                assign_ca1(rewards[e], k, 5)
        t5 = time.perf_counter()
        times = {
            "batched_inference": (t1 - t0) / n,
            "batched_credit": (t2 - t1) / n,
            "loop_inference": (t4 - t3) / m,
            "loop_credit": (t5 - t4) / m,
        }
        best = {k: min(v, best.get(k, np.inf)) for k, v in times.items()}
    best["batched"] = best["batched_inference"] + best["batched_credit"]
    best["loop"] = best["loop_inference"] + best["loop_credit"]
    return {k: 1.0 / v for k, v in best.items()}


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

    speed = core_speed(args.episodes)
    for part, what in (
        ("", "core (inference + credit)"),
        ("_inference", "  predictor inference"),
        ("_credit", "  credit (eq. 1, key action, CA_1)"),
    ):
        b, lp = speed["batched" + part], speed["loop" + part]
        print(
            f"{what:36s} one thread, {args.episodes} episodes (T = p = 50): batched {b:8.0f} episodes/s, "
            f"per-episode loop {lp:6.0f} episodes/s -> {b / lp:5.1f}x"
        )
    tmp = Path(tempfile.mkdtemp(prefix="kaoffline-bench-annotate-"))
    try:
        collect(
            CollectConfig(
                env_id="FetchSlide-v4",
                out=str(tmp / "slide"),
                episodes=args.accuracy_episodes,
                policy="scripted",
                noise_std=0.1,
                seed=5,
                workers=2,
            ),
            progress=False,
        )
        train_predictor([str(tmp / "slide")], str(tmp / "pred"), TrainConfig(epochs=args.epochs, lr=1e-3, seed=0))
        e2e = []
        for attempt in range(3):  # the first call also pays one-time imports and caches
            shutil.rmtree(tmp / "ann", ignore_errors=True)
            t = time.perf_counter()
            r = annotate_dataset(
                str(tmp / "slide"), str(tmp / "pred"), str(tmp / "ann"), AnnotateConfig(strategy="zone")
            )
            e2e.append(time.perf_counter() - t)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(
        f"annotate_dataset end to end (read, predict, detect, assign, write), {r['episodes']} episodes: "
        f"{r['episodes'] / min(e2e):6.0f} episodes/s best of 3, first call {r['episodes'] / e2e[0]:6.0f} "
        f"(predictor load included)"
    )
    for v in ("orig", "final"):
        acc = r[v]["key_action_accuracy"]
        print(
            f"key-action accuracy, {v:5s} goal: {acc['within_tolerance']}/{acc['episodes']} successful episodes "
            f"within +-1 step of the last contact = {acc['accuracy']:.1%}; inside the contact span "
            f"{acc['span_accuracy']:.1%}"
        )
    print(
        f"  (predictor: {args.accuracy_episodes} scripted FetchSlide episodes, noise 0.1, {args.epochs} epochs, "
        "lr 1e-3, batch 128, hindsight on; the paper's lr 1e-4 needs more epochs)"
    )


if __name__ == "__main__":
    from kaoffline.cpu import describe

    print(f"CPU: {describe()}", flush=True)  # a figure without its CPU is not comparable
    main()
