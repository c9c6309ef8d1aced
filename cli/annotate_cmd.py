"""`ka annotate`: key actions and reassigned rewards into a new LeRobot dataset.

    ka annotate --dataset datasets/slide --predictor runs/predictor --strategy ca2 --out datasets/slide-ca2
    ka annotate --dataset datasets/push --predictor runs/push-pred --strategy ca1 --distribution-length 5 \
        --out datasets/push-ca1

Adds, for the goal variants `orig` (episode goal) and `final` (hindsight goal):
annotation.<v>.predicted_reward (p), .key_action, .credited, .reward. The input is never changed.
"""

from __future__ import annotations

import argparse


def add_parser(sub) -> None:
    p = sub.add_parser("annotate", help="detect key actions and reassign rewards", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", required=True, help="a LeRobot dataset or an MCAP recording")
    p.add_argument("--predictor", required=True, help="a folder from `ka train predictor`")
    p.add_argument("--strategy", required=True, choices=["ca1", "ca2", "zone"])
    p.add_argument("--distribution-length", type=int, default=5, help="D of CA_1")
    p.add_argument("--offset-length", default="auto", help="O of CA_2: auto (up to the first success) or N")
    p.add_argument("--min-nominations", type=int, default=2)
    p.add_argument("--out", required=True)


def run(args) -> int:
    from kaoffline.annotate import AnnotateConfig, annotate_dataset
    from kaoffline.data.schema import DataError

    offset = None
    if args.offset_length != "auto":
        try:
            offset = int(args.offset_length)
        except ValueError:
            raise DataError(f"--offset-length {args.offset_length}: expected auto or a positive number") from None
        if offset <= 0:
            raise DataError(f"--offset-length {offset}: expected auto or a positive number")
    if args.distribution_length <= 0 or args.min_nominations <= 0:
        raise DataError("--distribution-length and --min-nominations: expected positive numbers")
    cfg = AnnotateConfig(strategy=args.strategy, distribution_length=args.distribution_length, offset_length=offset,
                         min_nominations=args.min_nominations)
    r = annotate_dataset(args.dataset, args.predictor, args.out, cfg)
    print(f"annotated {r['episodes']} episodes ({r['frames']} frames) with {args.strategy}: {r['out']}")
    for v in ("orig", "final"):
        s = r[v]
        line = (f"  {v:5s} goal: {s['successful_episodes']} successful episodes ({s['successful_from_start']} from the "
                f"first step), {s['key_actions']} key actions")
        acc = s.get("key_action_accuracy")
        if acc and acc["episodes"]:
            line += (f"; of {acc['episodes']} that reach the goal and touch the object, key action within "
                     f"+-{acc['tolerance_steps']} step of the last contact in "
                     f"{acc['within_tolerance']}/{acc['episodes']} ({acc['accuracy']:.1%}), inside the contact span "
                     f"in {acc['within_contact_span']} ({acc['span_accuracy']:.1%})")
        print(line)
    return 0
