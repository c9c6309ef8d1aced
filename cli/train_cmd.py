"""`ka train predictor`: train the rewards-prediction model offline on collected datasets.

    ka train predictor --dataset datasets/slide-scripted --dataset datasets/slide-random \
        --out runs/predictor --horizon 50 --epochs 20 --seed 0

Writes model.safetensors (weights + input normaliser), config.json (model, training, source
datasets with fingerprints), metrics.json (held-out Brier score and AUROC per prediction offset)
and loss.png. (`ka train policy` arrives with DDPG+HER.)
"""

from __future__ import annotations

import argparse


def add_parser(sub) -> None:
    p = sub.add_parser("train", help="train the predictor (and, later, the policy)", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    what = p.add_subparsers(dest="what", required=True)
    pr = what.add_parser("predictor", help="train the rewards-prediction model", description=__doc__,
                         formatter_class=argparse.RawDescriptionHelpFormatter)
    pr.add_argument("--dataset", action="append", required=True, help="a collected dataset (repeatable)")
    pr.add_argument("--out", required=True)
    pr.add_argument("--horizon", type=int, default=50, help="prediction length p")
    pr.add_argument("--epochs", type=int, default=20)
    pr.add_argument("--batch-size", type=int, default=128)
    pr.add_argument("--lr", type=float, default=1e-4)
    pr.add_argument("--seed", type=int, default=0)
    pr.add_argument("--no-hindsight", action="store_true", help="no hindsight relabelling of goals")
    pr.add_argument("--no-progress", action="store_true")


def run(args) -> int:
    from kaoffline.predictor.run import train_predictor
    from kaoffline.predictor.train import TrainConfig

    if args.horizon <= 0 or args.epochs <= 0:
        from kaoffline.data.schema import DataError

        raise DataError(f"--horizon {args.horizon} --epochs {args.epochs}: expected positive numbers")
    tcfg = TrainConfig(horizon=args.horizon, epochs=args.epochs, batch_size=args.batch_size, lr=args.lr, seed=args.seed,
                       hindsight=not args.no_hindsight)
    if args.no_progress:
        summary = train_predictor(args.dataset, args.out, tcfg)
    else:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

        with Progress(TextColumn("predictor"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[loss]}")) as bar:
            task = bar.add_task("train", total=tcfg.epochs, loss="")
            summary = train_predictor(args.dataset, args.out, tcfg, progress=lambda e, tr, va: bar.update(
                task, completed=e, loss=f"train {tr:.4f}  held-out {va:.4f}"))
    m = summary["metrics"]
    print(f"trained on {summary['episodes']} episodes ({summary['train_examples']} examples, "
          f"{summary['held_out_episodes']} episodes held out): {summary['out']}")
    if m:
        for j in sorted({0, len(m["brier"]) // 4, len(m["brier"]) // 2, len(m["brier"]) - 1}):
            print(f"  offset {j:3d}: Brier {m['brier'][j]:.4f}  AUROC {m['auroc'][j]:.3f}  positives {m['positive_rate'][j]:.1%}")
    print(f"  loss curve: {summary['out']}/loss.png")
    return 0
