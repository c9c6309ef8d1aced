"""d3rlpy 2.8's TD3+BC or IQL on a kaoffline dataset: the peer rows of the offline study (docs/offline.md).

    python3 -m uv sync --frozen --inexact --group peer
    .venv/bin/python scripts/peer_d3rlpy.py --dataset datasets/offline/push-medium --algo td3bc --seed 0 \\
        --epochs 100 --out results/offline/peer/push-medium-td3bc-s0

The dataset goes through our Minari export (`ka convert --to minari`) and
`kaoffline.data.minari_io.to_d3rlpy` (d3rlpy's own `get_minari` shifts every later episode; see
tests/data/test_minari.py): the desired goal concatenated to the observation, no relabelling, the
original sparse rewards. As ours: 3 x 256 ReLU actor and critics, batch 256, gamma 0.98, Adam 1e-3,
an epoch of 2000 updates, one thread; observations standardised on the dataset (TD3+BC's own
recipe; ours normalises with running statistics and clips). The rest is d3rlpy's: TD3+BC's twin
critics, target smoothing and delayed actor, alpha 2.5; IQL's expectile 0.7 and temperature 3.

The last policy is evaluated like `ka eval` (the same 1000 goals: seed 0 of the evaluation stream),
into OUT/eval-last (eval.json, episodes.npz), so the offline report pairs it by goal with ours.
OUT/progress.csv has d3rlpy's losses per epoch. The model is not saved: d3rlpy saves with pickle,
and nothing kaoffline loads may run code.
"""

from __future__ import annotations

import argparse
import csv
import json
import tempfile
import time
from pathlib import Path

import numpy as np


def build(algo: str, seed: int):
    import d3rlpy
    from d3rlpy.models.encoders import VectorEncoderFactory
    from d3rlpy.preprocessing import StandardObservationScaler

    d3rlpy.seed(seed)
    nets = VectorEncoderFactory(hidden_units=[256, 256, 256], activation="relu")
    common = dict(
        batch_size=256,
        gamma=0.98,
        actor_learning_rate=1e-3,
        critic_learning_rate=1e-3,
        actor_encoder_factory=nets,
        critic_encoder_factory=nets,
        observation_scaler=StandardObservationScaler(),
    )
    if algo == "td3bc":
        return d3rlpy.algos.TD3PlusBCConfig(alpha=2.5, **common).create(device="cpu:0")
    return d3rlpy.algos.IQLConfig(value_encoder_factory=nets, **common).create(device="cpu:0")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dataset", required=True, help="a kaoffline LeRobot dataset (goal env)")
    p.add_argument("--algo", choices=("td3bc", "iql"), required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--epochs", type=int, default=100, help="epochs of --updates (default: 100)")
    p.add_argument("--updates", type=int, default=2000, help="updates an epoch (default: 2000)")
    p.add_argument("--eval-episodes", type=int, default=1000)
    p.add_argument("--out", required=True, help="folder to write (must not exist)")
    args = p.parse_args(argv)

    import torch

    from kaoffline.cpu import describe
    from kaoffline.data import convert
    from kaoffline.data.minari_io import to_d3rlpy
    from kaoffline.data.reader import read_provenance
    from kaoffline.evaluate.run import evaluate_actions

    out = Path(args.out)
    if out.exists():
        raise SystemExit(f"peer_d3rlpy: {out} exists; choose another --out")
    torch.set_num_threads(1)
    provenance = read_provenance(Path(args.dataset))
    # far-zone data is evaluated on the far goals, as our runs on it are
    env_id, zone = provenance["env_id"], provenance.get("zone", "all")
    print(f"CPU: {describe()}")
    with tempfile.TemporaryDirectory() as tmp:
        minari = Path(tmp) / "kaoffline" / "peer-v0"
        convert(args.dataset, minari, to="minari")
        dataset = to_d3rlpy(minari)
    import logging

    import structlog
    from d3rlpy.logging import NoopAdapterFactory

    structlog.configure(wrapper_class=structlog.make_filtering_bound_logger(logging.WARNING))  # d3rlpy's info lines
    algo = build(args.algo, args.seed)

    rows = []
    start = time.perf_counter()
    for epoch, metrics in algo.fitter(
        dataset,
        n_steps=args.epochs * args.updates,
        n_steps_per_epoch=args.updates,
        logger_adapter=NoopAdapterFactory(),
        show_progress=False,
        save_interval=10**9,
    ):
        rows.append({"epoch": epoch, "wall_time_s": round(time.perf_counter() - start, 2), **metrics})
        print(
            f"epoch {epoch}/{args.epochs}  {time.perf_counter() - start:.0f} s  "
            + "  ".join(f"{k} {v:.4g}" for k, v in metrics.items()),
            flush=True,
        )

    def act_batch(obs: list[dict], rngs) -> np.ndarray:
        x = np.stack([np.concatenate([o["observation"], o["desired_goal"]]) for o in obs]).astype(np.float32)
        return np.asarray(algo.predict(x), np.float32)

    out.mkdir(parents=True)
    with open(out / "progress.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    summary = evaluate_actions(
        act_batch,
        f"d3rlpy {args.algo} (last, epoch {args.epochs})",
        env_id,
        str(out / "eval-last"),
        args.eval_episodes,
        zone=zone,
    )
    (out / "config.json").write_text(
        json.dumps(
            {
                "algo": args.algo,
                "dataset": Path(args.dataset).name,
                "env_id": env_id,
                "zone": zone,
                "seed": args.seed,
                "epochs": args.epochs,
                "updates_per_epoch": args.updates,
                "d3rlpy": __import__("d3rlpy").__version__,
                "cpu": describe(),
            },
            indent=2,
        )
        + "\n"
    )
    print(f"last policy: {100 * summary['success_rate']:.1f}% of {summary['n_episodes']} episodes -> {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
