r"""`ka train`: train the two models of the pipeline.

    ka train predictor --dataset datasets/push --out runs/predictor        # the rewards-prediction model
    ka train policy --env FetchPush-v4 --out runs/push-ca1 --dataset datasets/push-ca1 \
        --predictor runs/predictor --ca ca1 --her final                    # DDPG+HER + credit assignment

`ka train predictor --help` and `ka train policy --help` list the options of each.
"""

from __future__ import annotations

PREDICTOR_DOC = r"""`ka train predictor`: train the rewards-prediction model offline on collected datasets.

    ka train predictor --dataset datasets/slide-scripted --dataset datasets/slide-random \
        --out runs/predictor --horizon 50 --epochs 20 --seed 0

Writes model.safetensors (weights + input normaliser), config.json (model, training, source
datasets with fingerprints), metrics.json (held-out Brier score and AUROC per prediction offset)
and loss.png.
"""

POLICY_DOC = r"""`ka train policy`: DDPG+HER (the paper's Algorithm 1) with credit assignment in the minibatch.

    ka train policy --env FetchPush-v4 --out runs/push-ca1 --dataset datasets/push-ca1 \
        --predictor runs/predictor --ca ca1 --her final --epochs 50 --seed 0

Defaults from the paper's Appendix A. Writes checkpoints/{last,best}, progress.csv and curves.png
into --out; the same command on the same --out continues an interrupted run.
"""


def add_parser(sub) -> None:
    p = sub.add_parser("train", help="train the rewards predictor or the policy", description=__doc__)
    what = p.add_subparsers(dest="what", required=True)
    what.add_parser(
        "predictor",
        help="train the rewards-prediction model offline",
        description=PREDICTOR_DOC,
        fill=_predictor_options,
    )
    what.add_parser("policy", help="train DDPG+HER (+ credit assignment)", description=POLICY_DOC, fill=_policy_options)


def _predictor_options(p) -> None:
    from kaoffline.predictor.train import TrainConfig  # loads torch: only when `ka train predictor` runs
    from kaoffline.settings import add_dataclass_arguments

    p.add_argument("--dataset", action="append", required=True, help="a collected dataset (repeatable)")
    p.add_argument("--out", required=True, help="the predictor folder to write (must not exist)")
    add_dataclass_arguments(p, TrainConfig)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _policy_options(p) -> None:
    from kaoffline.rl.config import PolicyTrainConfig
    from kaoffline.settings import add_dataclass_arguments

    add_dataclass_arguments(p, PolicyTrainConfig)
    p.add_argument("--no-progress", action="store_true", help="plain lines instead of the progress bar")


def run(args) -> int:
    return run_policy(args) if args.what == "policy" else run_predictor(args)


def run_predictor(args) -> int:
    from rich.progress import BarColumn, MofNCompleteColumn, TextColumn

    from kaoffline.cli.progress import LazyBar
    from kaoffline.predictor.run import train_predictor
    from kaoffline.predictor.train import TrainConfig
    from kaoffline.settings import check_fields, config_from_args

    tcfg = config_from_args(TrainConfig, args)
    check_fields(tcfg)  # before anything is read, drawn or written
    with LazyBar(
        TextColumn("predictor"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[loss]}"),
        total=tcfg.epochs,
        description="train",
        loss="",
        disable=args.no_progress,
    ) as bar:
        summary = train_predictor(
            args.dataset,
            args.out,
            tcfg,
            progress=lambda e, tr, va: bar.update(completed=e, loss=f"train {tr:.4f}  held-out {va:.4f}"),
        )
    m = summary["metrics"]
    print(
        f"trained on {summary['episodes']} episodes ({summary['train_examples']} examples, "
        f"{summary['held_out_episodes']} episodes held out): {summary['out']}"
    )
    if m:
        for j in sorted({0, len(m["brier"]) // 4, len(m["brier"]) // 2, len(m["brier"]) - 1}):
            print(
                f"  offset {j:3d}: Brier {m['brier'][j]:.4f}  AUROC {m['auroc'][j]:.3f}  positives {m['positive_rate'][j]:.1%}"
            )
    print(f"  loss curve: {summary['out']}/loss.png")
    return 0


def run_policy(args) -> int:
    from kaoffline.rl.config import PolicyTrainConfig
    from kaoffline.settings import config_from_args

    cfg = config_from_args(PolicyTrainConfig, args)
    cfg.validate()  # before torch loads, anything is drawn or the run directory is made
    from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn

    from kaoffline.cli.progress import LazyBar
    from kaoffline.rl.train import train_policy

    with LazyBar(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
        total=cfg.cycles,
        description="epoch 1",
        info="",
        disable=args.no_progress,
    ) as bar:
        state = {"epoch": 1}

        def on_cycle(cycle, train_success):
            bar.update(
                completed=cycle, info=f"train success {train_success:.0%}" if train_success == train_success else ""
            )

        def on_epoch(row):
            bar.line(
                f"epoch {row['epoch']:3d}  test success {row['test_success_rate']:.0%}  mean Q {row['mean_q']:.2f}  "
                f"critic {row['critic_loss']:.4f}  {row['wall_time_s']:.0f} s"
            )
            state["epoch"] = row["epoch"] + 1
            bar.reset(total=cfg.cycles, description=f"epoch {state['epoch']}")

        summary = train_policy(cfg, on_epoch=on_epoch, on_cycle=on_cycle)
    if summary["resumed_from_epoch"]:
        print(f"continued from epoch {summary['resumed_from_epoch']}")
    print(
        f"best test success {summary['best_test_success_rate']:.0%} over {summary['epochs']} epochs: {summary['out']}"
    )
    print(
        f"  progress: {summary['out']}/progress.csv  curves: {summary['out']}/curves.png  "
        f"best policy: {summary['out']}/checkpoints/best"
    )
    return 0
