r"""`ka annotate`: key actions and reassigned rewards into a new LeRobot dataset.

    ka annotate --dataset datasets/slide --predictor runs/predictor --strategy ca2 --out datasets/slide-ca2
    ka annotate --dataset datasets/push --predictor runs/push-pred --strategy ca1 --distribution-length 5 \
        --out datasets/push-ca1

    ka annotate --dataset datasets/slide --predictor runs/predictor --strategy ca1 --decisive --workers 2 \
        --out datasets/slide-ca1-decisive
    ka annotate --dataset datasets/slide --predictor runs/predictor --strategy oracle-ca1 --out datasets/slide-oracle

Adds, for the goal variants `orig` (episode goal) and `final` (hindsight goal):
annotation.<v>.predicted_reward (p), .key_action, .credited, .reward; with --decisive (implied by
the oracle strategies) also .decisive, the step found by replaying the episode (docs/decisive.md).
The input is never changed.
"""

from __future__ import annotations


def add_parser(sub) -> None:
    sub.add_parser("annotate", help="detect key actions and reassign rewards", description=__doc__, fill=_options)


def _options(p) -> None:
    from kaoffline.annotate.decisive import DecisiveConfig
    from kaoffline.credit import CreditConfig
    from kaoffline.settings import add_dataclass_arguments

    p.add_argument("--dataset", required=True, help="a LeRobot dataset or an MCAP recording (only read)")
    p.add_argument("--predictor", required=True, help="a folder from `ka train predictor`")
    add_dataclass_arguments(p, CreditConfig, overrides={"strategy": {"required": True}})
    add_dataclass_arguments(p, DecisiveConfig)
    p.add_argument("--no-progress", action="store_true", help="no progress bar for the replays")
    p.add_argument("--out", required=True, help="the annotated dataset to write (must not exist)")


def run(args) -> int:
    from kaoffline.annotate.decisive import DecisiveConfig
    from kaoffline.credit import CreditConfig
    from kaoffline.settings import config_from_args

    cfg, dcfg = config_from_args(CreditConfig, args), config_from_args(DecisiveConfig, args)
    cfg.validate()  # before torch loads and anything is read or written
    dcfg.validate()
    from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeRemainingColumn

    from kaoffline.annotate import annotate_dataset
    from kaoffline.cli.progress import LazyBar
    from kaoffline.data.card import accuracy_phrases

    bar = LazyBar(
        TextColumn("decisive steps"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        total=0,
        disable=args.no_progress,
    )
    with bar:
        r = annotate_dataset(
            args.dataset,
            args.predictor,
            args.out,
            cfg,
            dcfg,
            progress=lambda done, total: bar.update(completed=done, total=total),
        )
    print(f"annotated {r['episodes']} episodes ({r['frames']} frames) with {args.strategy}: {r['out']}")
    for v in ("orig", "final"):
        s = r[v]
        line = (
            f"  {v:5s} goal: {s['successful_episodes']} successful episodes ({s['successful_from_start']} from the "
            f"first step), {s['key_actions']} key actions"
        )
        contact, decisive = accuracy_phrases(s, dcfg.continuation)
        print(line + (f"; {contact}" if contact else ""))
        if decisive:
            print(f"        {decisive}")
    return 0
