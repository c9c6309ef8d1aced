"""`ka eval`: score a trained policy on deterministic episodes (the paper's Figs. 16-17).

    ka eval --policy runs/push --env FetchPush-v4 --episodes 1000 --out runs/push/eval

Writes eval.json (success rate, 95% interval, per-zone rates, failure distances), dot_maps.png
(success and failure goal positions with the near/far boundary) and failure_distance.png.
"""

from __future__ import annotations

import argparse


def add_parser(sub) -> None:
    p = sub.add_parser("eval", help="evaluate a trained policy", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", required=True, help="run directory (its best checkpoint) or checkpoint folder")
    p.add_argument("--env", required=True, dest="env_id")
    p.add_argument("--zone", default="all")
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--out", required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--record", help="also write the episodes as a LeRobot dataset here")
    p.add_argument("--no-progress", action="store_true")


def run(args) -> int:
    from kaoffline.data.schema import DataError
    from kaoffline.envs import make_env
    from kaoffline.evaluate import evaluate_policy

    if args.episodes <= 0:
        raise DataError(f"--episodes {args.episodes}: expected a positive number")
    make_env(args.env_id, zone=args.zone).close()  # a bad --env / --zone fails here in one line
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    with Progress(TextColumn("eval"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[info]}"),
                  disable=args.no_progress) as bar:
        task = bar.add_task("eval", total=args.episodes, info="")
        s = evaluate_policy(args.policy, args.env_id, args.out, args.episodes, args.zone, args.seed, args.record,
                            progress=lambda n, rate: bar.update(task, completed=n, info=f"success {rate:.1%}"))
    lo, hi = s["ci95"]
    print(f"{s['env_id']} {s['n_episodes']} episodes: success {s['success_rate']:.1%} (95% CI {lo:.1%}-{hi:.1%})")
    for z, v in s["zones"].items():
        if v["n_episodes"]:
            print(f"  {z:4s}: {v['success_rate']:.1%} of {v['n_episodes']}")
    print(f"  {s['out']}/eval.json  {s['out']}/dot_maps.png  {s['out']}/failure_distance.png")
    return 0
