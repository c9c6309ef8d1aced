"""`ka eval`: score a trained policy on deterministic episodes (the paper's Figs. 16-17).

    ka eval --policy runs/push --env FetchPush-v4 --episodes 1000 --out runs/push/eval

Writes eval.json (success rate, 95% interval, per-zone rates, failure distances), dot_maps.png
(success and failure goal positions with the near/far boundary) and failure_distance.png; with
--video N also episode-<i>.mp4 of the first N episodes (replayed offscreen: MUJOCO_GL=egl or
osmesa), the same numbers either way.
"""

from __future__ import annotations

from pathlib import Path


def add_parser(sub) -> None:
    p = sub.add_parser("eval", help="evaluate a trained policy", description=__doc__)
    p.add_argument("--policy", required=True, help="run directory (its best checkpoint) or checkpoint folder")
    p.add_argument("--env", required=True, dest="env_id", help="the Fetch task the policy was trained on")
    p.add_argument("--zone", default="all", help="goal zone of the episodes: all | near | far (FetchSlide-v4 only)")
    p.add_argument("--episodes", type=int, default=1000, help="deterministic episodes to run")
    p.add_argument("--out", required=True, help="folder of eval.json and the plots")
    p.add_argument("--seed", type=int, default=0, help="seed of the episodes")
    p.add_argument("--record", help="also write the episodes as a LeRobot dataset here")
    p.add_argument(
        "--video",
        type=int,
        default=0,
        metavar="N",
        help="also write the first N episodes as MP4 beside eval.json (successes and failures alike)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args) -> int:
    from kaoffline.data.schema import DataError
    from kaoffline.envs import check_env_zone

    if args.episodes <= 0:
        raise DataError(f"--episodes {args.episodes}: expected a positive whole number")
    if args.video < 0:
        raise DataError(f"--video {args.video}: expected a number of episodes to record, 0 or more")
    check_env_zone(args.env_id, args.zone)  # before the policy loads or anything is drawn
    from rich.progress import BarColumn, MofNCompleteColumn, TextColumn

    from kaoffline.cli.progress import LazyBar
    from kaoffline.evaluate import evaluate_policy

    with LazyBar(
        TextColumn("eval"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[info]}"),
        total=args.episodes,
        description="eval",
        info="",
        disable=args.no_progress,
    ) as bar:
        s = evaluate_policy(
            args.policy,
            args.env_id,
            args.out,
            args.episodes,
            args.zone,
            args.seed,
            args.record,
            progress=lambda n, rate: bar.update(completed=n, info=f"success {rate:.1%}"),
            video=args.video,
            video_progress=lambda k, n: bar.update(info=f"video {k}/{n} written"),
        )
    lo, hi = s["ci95"]
    print(f"{s['env_id']} {s['n_episodes']} episodes: success {s['success_rate']:.1%} (95% CI {lo:.1%}-{hi:.1%})")
    for z, v in s["zones"].items():
        if v["n_episodes"]:
            print(f"  {z:4s}: {v['success_rate']:.1%} of {v['n_episodes']}")
    print(f"  {s['out']}/eval.json  {s['out']}/dot_maps.png  {s['out']}/failure_distance.png")
    if s.get("videos"):
        last = f" .. {Path(s['videos'][-1]).name}" if len(s["videos"]) > 1 else ""
        print(f"  {len(s['videos'])} videos: {s['videos'][0]}{last}")
    return 0
