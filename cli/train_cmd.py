"""`ka train predictor`: train the rewards-prediction model offline on collected datasets.

    ka train predictor --dataset datasets/slide-scripted --dataset datasets/slide-random \
        --out runs/predictor --horizon 50 --epochs 20 --seed 0

Writes model.safetensors (weights + input normaliser), config.json (model, training, source
datasets with fingerprints), metrics.json (held-out Brier score and AUROC per prediction offset)
and loss.png.

    ka train policy --env FetchPush-v4 --out runs/push-ca1 --dataset datasets/push-ca1 \
        --predictor runs/predictor --ca ca1 --her final --epochs 50 --seed 0

DDPG+HER (the paper's Algorithm 1) with credit assignment in the minibatch; defaults from the
paper's Appendix A. Writes checkpoints/{last,best}, progress.csv and curves.png into --out;
the same command on the same --out continues an interrupted run.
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
    add_policy_parser(what)


def add_policy_parser(what) -> None:
    from kaoffline.rl.config import CA_STRATEGIES, MODES, PolicyTrainConfig

    d = PolicyTrainConfig(env_id="", out="")
    po = what.add_parser("policy", help="train DDPG+HER (+ credit assignment)", description=__doc__,
                         formatter_class=argparse.RawDescriptionHelpFormatter)
    po.add_argument("--env", required=True, dest="env_id")
    po.add_argument("--zone", default="all", help="all | near | far (FetchSlide-v4)")
    po.add_argument("--out", required=True, help="run directory")
    po.add_argument("--dataset", action="append", default=[], help="dataset loaded into the replay buffer (repeatable)")
    po.add_argument("--predictor", help="frozen rewards predictor (`ka train predictor`) for credit assignment")
    po.add_argument("--ca", default="none", choices=CA_STRATEGIES)
    po.add_argument("--her", default=d.her, choices=("future", "final", "none"))
    po.add_argument("--epochs", type=int, default=d.epochs)
    po.add_argument("--workers", type=int, default=d.workers, help="the paper's MPI workers: N x 2 episodes per cycle, N batches per step")
    po.add_argument("--mode", default=d.mode, choices=MODES)
    po.add_argument("--record", help="write every training rollout into this LeRobot dataset")
    po.add_argument("--seed", type=int, default=d.seed)
    po.add_argument("--cycles", type=int, default=d.cycles, help="cycles per epoch")
    po.add_argument("--batch-size", type=int, default=d.batch_size, help="per worker")
    po.add_argument("--precision", default=d.precision, choices=("auto", "fp32", "bf16"),
                    help="bf16: the hidden layers' matrix products in bf16 (output layers, losses and Adam in fp32), "
                         "~1.6x faster on CPUs with AMX or AVX512-BF16; auto (default): bf16 on those, else fp32")
    po.add_argument("--rollout-procs", type=int, default=d.rollout_procs,
                    help="processes stepping the rollouts (0: one per worker, up to the cores; 1: this process)")
    po.add_argument("--learner-threads", type=int, default=d.learner_threads,
                    help="threads of the updates (0: one per rollout process)")
    po.add_argument("--distribution-length", type=int, default=d.distribution_length, help="D of CA_1")
    po.add_argument("--offset-length", default="auto", help="O of CA_2: auto (up to the first success) or N")
    po.add_argument("--min-nominations", type=int, default=d.min_nominations)
    po.add_argument("--no-progress", action="store_true")


def run(args) -> int:
    if args.what == "policy":
        return run_policy(args)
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


def run_policy(args) -> int:
    from kaoffline.rl.train import PolicyTrainConfig, TrainError, train_policy

    if args.offset_length != "auto" and not args.offset_length.isdigit():
        raise TrainError(f"--offset-length {args.offset_length}: expected auto or a whole number")
    cfg = PolicyTrainConfig(
        env_id=args.env_id, out=args.out, zone=args.zone, datasets=args.dataset, predictor=args.predictor, ca=args.ca,
        her=args.her, epochs=args.epochs, workers=args.workers, mode=args.mode, record=args.record, seed=args.seed,
        cycles=args.cycles, batch_size=args.batch_size, precision=args.precision, rollout_procs=args.rollout_procs, learner_threads=args.learner_threads,
        distribution_length=args.distribution_length,
        offset_length=None if args.offset_length == "auto" else int(args.offset_length), min_nominations=args.min_nominations)
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[info]}"),
                  TimeElapsedColumn(), disable=args.no_progress) as bar:
        task = bar.add_task("epoch 1", total=cfg.cycles, info="")
        state = {"epoch": 1}

        def on_cycle(cycle, train_success):
            bar.update(task, completed=cycle, info=f"train success {train_success:.0%}" if train_success == train_success else "")

        def on_epoch(row):
            line = (f"epoch {row['epoch']:3d}  test success {row['test_success_rate']:.0%}  mean Q {row['mean_q']:.2f}  "
                    f"critic {row['critic_loss']:.4f}  {row['wall_time_s']:.0f} s")
            bar.console.print(line) if not args.no_progress else print(line, flush=True)
            state["epoch"] = row["epoch"] + 1
            bar.reset(task, total=cfg.cycles, description=f"epoch {state['epoch']}")

        summary = train_policy(cfg, on_epoch=on_epoch, on_cycle=on_cycle)
    if summary["resumed_from_epoch"]:
        print(f"continued from epoch {summary['resumed_from_epoch']}")
    print(f"best test success {summary['best_test_success_rate']:.0%} over {summary['epochs']} epochs: {summary['out']}")
    print(f"  progress: {summary['out']}/progress.csv  curves: {summary['out']}/curves.png  "
          f"best policy: {summary['out']}/checkpoints/best")
    return 0
