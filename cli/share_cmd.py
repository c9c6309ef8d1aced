"""`ka card`, `ka push`, `ka info`: make datasets something people can hand to each other.

ka card datasets/push-ca1                      # (re)write README.md, the dataset card
ka card merged --from datasets/a --from datasets/b  # provenance of a LeRobot merge, from its sources
ka push datasets/push-ca1 --repo-id me/push-ca1  # LeRobot's hub upload, card included
ka info datasets/push-ca1                      # also: run directories, predictors, eval outputs
ka report --run none=runs/none --eval none=runs/none/eval --dataset datasets/push-ca1 --out report
"""

from __future__ import annotations


def add_parsers(sub) -> None:
    c = sub.add_parser("card", help="write the dataset card (README.md)", description=__doc__)
    c.add_argument("dataset", help="a kaoffline LeRobot dataset folder")
    c.add_argument("--repo-id", help="the name the card shows (default kaoffline/<folder name>)")
    c.add_argument(
        "--from",
        dest="sources",
        action="append",
        default=[],
        metavar="SOURCE",
        help="a dataset LeRobot's merge was made of (repeatable, in merge order): first rebuild "
        "meta/kaoffline.json from theirs",
    )
    c.add_argument(
        "--zone", help="with --from: the merged dataset's goal zone (all, near, far), where the sources' differ"
    )
    p = sub.add_parser("push", help="publish a dataset on the Hugging Face Hub", description=__doc__)
    p.add_argument("dataset", help="a kaoffline LeRobot dataset folder")
    p.add_argument("--repo-id", required=True, help="the Hub dataset to push to (USER/NAME)")
    p.add_argument("--private", action="store_true", help="create the Hub dataset private")
    p.add_argument("--branch", help="push to this branch (default: the main branch)")
    i = sub.add_parser("info", help="summarise a dataset, run directory, predictor or eval output", description=__doc__)
    i.add_argument("path", help="a dataset, run directory, predictor or eval output")
    r = sub.add_parser(
        "report", help="write a markdown report of runs, evaluations and an annotated dataset", description=__doc__
    )
    r.add_argument("--run", action="append", default=[], help="NAME=RUN_DIR (repeatable)")
    r.add_argument(
        "--eval",
        action="append",
        default=[],
        help="NAME=EVAL_DIR (repeatable; evaluations of the same goals are also compared paired by goal)",
    )
    r.add_argument("--dataset", help="an annotated dataset: one predicted-reward heatmap")
    r.add_argument("--budget", default="", help="the budget, stated in the report")
    r.add_argument("--out", required=True, help="folder of report.md and its pictures")


def run(args) -> int:
    if args.command == "card":
        from kaoffline.data.card import write_card
        from kaoffline.data.schema import DataError
        from kaoffline.evaluate.info import kind_of

        if args.sources:
            from kaoffline.data.rebuild import rebuild_provenance

            rebuild_provenance(args.dataset, args.sources, args.zone)
        elif args.zone:
            raise DataError("--zone sets the goal zone of a provenance rebuilt with --from; give --from too")
        try:
            kind = kind_of(args.dataset)
        except DataError:  # its line lists what `ka info` reads; ka card reads datasets only
            kind = None
        if kind != "dataset":
            raise DataError(f"{args.dataset}: not a kaoffline LeRobot dataset (ka card writes dataset cards)")
        print(write_card(args.dataset, args.repo_id))
    elif args.command == "push":
        from kaoffline.data.hub import push_dataset

        push_dataset(args.dataset, args.repo_id, private=args.private or None, branch=args.branch)
        print(f"pushed {args.dataset} to https://huggingface.co/datasets/{args.repo_id}")
    elif args.command == "report":
        from kaoffline.evaluate.report import parse_named, write_report

        print(
            write_report(
                args.out, parse_named(args.run, "--run"), parse_named(args.eval, "--eval"), args.dataset, args.budget
            )
        )
    else:
        from kaoffline.evaluate.info import describe

        print(describe(args.path))
    return 0
