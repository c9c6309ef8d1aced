"""`ka reproduce`: the paper's experiment grid (experiments/paper.toml) as one resumable command.

    ka reproduce experiments/paper.toml --out runs/paper
    ka reproduce experiments/paper.toml --out runs/paper --only slide,slide-far --seeds 0
    ka reproduce experiments/paper.toml --out runs/paper --report-only
    ka reproduce experiments/paper.toml --out /shared/paper --address HEAD:6379     # a Ray cluster

Runs every (experiment, method, seed) of the spec as a Ray Tune trial into
--out/<experiment>/<method>-s<seed> (a `ka train policy` run directory), builds the predictors
they need once per recipe (--out/predictors/<hash>), evaluates each run's best and last policy,
and writes --out/report. Run the same command again to continue: finished runs are skipped,
interrupted ones continue from their last whole epoch. See docs/reproduce.md.
"""

from __future__ import annotations


def add_parser(sub) -> None:
    p = sub.add_parser("reproduce", help="run the paper's experiment grid on Ray Tune (resumable)", description=__doc__)
    p.add_argument("spec", help="the experiment spec (TOML), e.g. experiments/paper.toml")
    p.add_argument("--out", required=True, help="folder of the grid: runs, predictors, report (shared on a cluster)")
    p.add_argument("--only", help="comma-separated experiments to run (default: all)")
    p.add_argument("--seeds", help="comma-separated seeds to run (default: each experiment's)")
    p.add_argument("--epochs", type=int, help="train the selected runs to this many epochs instead of the spec's")
    p.add_argument(
        "--address", help="a Ray cluster (HOST:6379, ray://HOST:10001 or auto); default: a local Ray on this machine"
    )
    p.add_argument("--report-only", action="store_true", help="rebuild --out/report from what is there; run nothing")
    p.add_argument("--max-failures", type=int, default=3, help="retries of a crashed run, from its last checkpoint")
    p.add_argument("--no-progress", action="store_true", help="plain lines instead of the live table")


def run(args) -> int:
    from kaoffline.reproduce.driver import reproduce
    from kaoffline.reproduce.spec import parse_list

    summary = reproduce(
        args.spec,
        args.out,
        only=parse_list("--only", args.only),
        seeds=parse_list("--seeds", args.seeds, int),
        epochs=args.epochs,
        address=args.address,
        report_only=args.report_only,
        max_failures=args.max_failures,
        progress=not args.no_progress,
    )
    report = summary["report"]
    if args.report_only:
        print(f"report rebuilt: {report}/report.md")
        return 0
    if not summary["ran"]:
        print(
            f"nothing to do: all {len(summary['runs'])} selected runs are finished; report rebuilt: {report}/report.md"
        )
        return 0
    if summary["failed"] or summary["refused"]:
        if summary["failed"]:
            print(
                f"{len(summary['failed'])} runs failed after their retries: {', '.join(summary['failed'])}; "
                "run the same command to try them again"
            )
        if summary["refused"]:
            print(
                f"{len(summary['refused'])} runs refused to continue (their run directories hold another setting, "
                f"see above): {', '.join(summary['refused'])}"
            )
        print(f"report (of what finished): {report}/report.md")
        return 1
    print(f"done: {len(summary['ran'])} runs trained and evaluated; report: {report}/report.md")
    return 0
