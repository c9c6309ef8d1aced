"""What key-action accuracy on FetchSlide takes: the share of successful episodes whose detected
key action lies within +-1 step of the last gripper-object contact, per predictor recipe.

    .venv/bin/python bench/key_action_accuracy.py [--out results/key_action_accuracy.txt]

Each recipe trains a predictor (4 x 64 tanh, batch 128, lr 1e-3, hindsight on) on scripted
FetchSlide episodes collected here and annotates one fixed evaluation set of 600 episodes
(seed 5, noise 0.1) of the same expert with the zone strategy. Three experts: `scripted` (a
steady push over several contact steps), `scripted-strike` (one hit from a run-up) and
`scripted-random-strike` (one hit from rest whose strength is drawn at the hit). Besides the
accuracy it prints where the other keys fall: before the first contact (by more than a step) or
after the last contact (by more than a step), and the median of key - last contact.
25-40 minutes on one core (`--expert`, `--episodes`, `--epochs` pick recipes).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

# (expert, training episodes, training seed, epochs); the evaluation set is seed 5, 600 episodes
RECIPES = [
    ("scripted", 600, 5, 10),
    ("scripted", 600, 5, 50),
    ("scripted", 2000, 6, 20),
    ("scripted-strike", 600, 5, 50),
    ("scripted-strike", 2000, 6, 20),
    ("scripted-random-strike", 600, 5, 50),
    ("scripted-random-strike", 2000, 6, 20),
    ("scripted-random-strike", 5000, 6, 20),
    ("scripted-random-strike", 5000, 6, 40),
]


def key_positions(root: Path, variant: str) -> dict[str, float]:
    from kaoffline.data import read_frames
    from kaoffline.data.episodes import episodes_array
    from kaoffline.envs import contact_bounds

    ep = episodes_array(read_frames(root, columns=[f"annotation.{variant}.key_action", "complementary_info.contact"]))
    key = ep[f"annotation.{variant}.key_action"][..., 0]
    has_contact, first, last = contact_bounds(ep["complementary_info.contact"][..., 0].astype(bool))
    has = key.any(1) & has_contact
    k = key.argmax(1)
    return {
        "before": float(np.mean((k < first - 1)[has])),
        "after": float(np.mean((k > last + 1)[has])),
        "median": float(np.median((k - last)[has])),
    }


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--out", default=None, help="also write the table here")
    p.add_argument("--expert", action="append", help="only the recipes of this expert (repeatable)")
    p.add_argument(
        "--episodes", action="append", type=int, help="only the recipes with this many training episodes (repeatable)"
    )
    p.add_argument("--epochs", action="append", type=int, help="only the recipes with this many epochs (repeatable)")
    args = p.parse_args()
    import logging

    import torch

    logging.getLogger("lerobot.utils.import_utils").setLevel(logging.ERROR)
    torch.set_num_threads(1)
    from kaoffline.annotate import AnnotateConfig, annotate_dataset
    from kaoffline.collect import CollectConfig, collect
    from kaoffline.predictor.run import train_predictor
    from kaoffline.predictor.train import TrainConfig

    tmp = Path(tempfile.mkdtemp(prefix="kaoffline-bench-accuracy-"))

    def dataset(expert: str, episodes: int, seed: int) -> str:
        path = tmp / f"{expert}-{episodes}-s{seed}"
        if not path.exists():
            collect(
                CollectConfig(
                    env_id="FetchSlide-v4",
                    out=str(path),
                    episodes=episodes,
                    policy=expert,
                    noise_std=0.1,
                    seed=seed,
                    workers=1,
                ),
                progress=False,
            )
        return str(path)

    lines = [
        "FetchSlide-v4 key-action accuracy (key within +-1 step of the last contact), zone strategy,",
        "evaluation set: 600 episodes of the same expert (noise 0.1, seed 5); predictor lr 1e-3, batch 128, hindsight on",
        f"{'expert':16s} {'train eps':>9s} {'epochs':>6s} | {'variant':7s} {'accuracy':>16s} {'in span':>8s} "
        f"{'early':>6s} {'late':>6s} {'median key-last':>15s}",
    ]
    print("\n".join(lines), flush=True)
    try:
        for expert, episodes, seed, epochs in RECIPES:
            if (
                (args.expert and expert not in args.expert)
                or (args.episodes and episodes not in args.episodes)
                or (args.epochs and epochs not in args.epochs)
            ):
                continue
            evaluation = dataset(expert, 600, 5)
            train = dataset(expert, episodes, seed)
            pred = tmp / f"pred-{expert}-{episodes}-{epochs}"
            train_predictor([train], str(pred), TrainConfig(epochs=epochs, lr=1e-3, seed=0))
            out = tmp / "annotated"
            shutil.rmtree(out, ignore_errors=True)
            summary = annotate_dataset(evaluation, str(pred), str(out), AnnotateConfig(strategy="zone"))
            for v in ("orig", "final"):
                acc, pos = summary[v]["key_action_accuracy"], key_positions(out, v)
                line = (
                    f"{expert:16s} {episodes:9d} {epochs:6d} | {v:7s} "
                    f"{acc['within_tolerance']:4d}/{acc['episodes']:<4d} = {acc['accuracy']:5.1%} "
                    f"{acc['span_accuracy']:8.1%} {pos['before']:6.0%} {pos['after']:6.0%} {pos['median']:15.0f}"
                )
                lines.append(line)
                print(line, flush=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    lines.append("early: key more than a step before the first contact; late: more than a step after the last")
    if args.out:
        Path(args.out).write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    from kaoffline.cpu import describe

    print(f"CPU: {describe()}", flush=True)  # a figure without its CPU is not comparable
    main()
