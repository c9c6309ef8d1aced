"""`ka collect`: roll out a behaviour policy into a LeRobot v3 dataset and/or an MCAP recording.

    ka collect --env FetchSlide-v4 --zone far --policy scripted --episodes 200 --seed 0 \
        --out datasets/slide-far --format both --workers 2
"""

from __future__ import annotations

import json
from pathlib import Path


def add_parser(sub) -> None:
    p = sub.add_parser("collect", help="collect env rollouts into a dataset", description=__doc__,
                       formatter_class=__import__("argparse").RawDescriptionHelpFormatter)
    p.add_argument("--env", required=True, dest="env_id", help="FetchReach-v4 | FetchPush-v4 | FetchPickAndPlace-v4 | FetchSlide-v4")
    p.add_argument("--zone", default="all", help="all | near | far (goal zones of FetchSlide-v4)")
    p.add_argument("--policy", default="random",
                   help="random | scripted | scripted-strike | scripted-random-strike (FetchSlide) | PATH to a policy checkpoint")
    p.add_argument("--episodes", type=int, required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="output folder (continued if it holds the same kind of run)")
    p.add_argument("--format", default="lerobot", choices=["lerobot", "mcap", "both"])
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--noise-std", type=float, default=0.0, help="Gaussian action noise")
    p.add_argument("--random-eps", type=float, default=0.0, help="probability of a uniform random action")
    p.add_argument("--flush-every", type=int, default=100, help="episodes per written batch")
    p.add_argument("--no-progress", action="store_true")


def run(args) -> int:
    from kaoffline.collect import CollectConfig, collect

    cfg = CollectConfig(env_id=args.env_id, out=args.out, episodes=args.episodes, policy=args.policy, zone=args.zone,
                        seed=args.seed, format=args.format, workers=args.workers, noise_std=args.noise_std,
                        random_eps=args.random_eps, flush_every=args.flush_every)
    summary = collect(cfg, progress=not args.no_progress)
    print(describe(summary))
    return 0


def describe(summary: dict) -> str:
    from kaoffline.data.lerobot_io import read_frames, read_info

    lines = [f"wrote {summary['new_episodes']} new episodes ({summary['episodes']} in all) to {summary['out']}"]
    if summary["new_episodes"]:
        lines.append(f"  {summary['episodes_per_s']:.1f} episodes/s, success rate of the new episodes "
                     f"{summary['new_success_rate']:.1%}")
    if summary["format"] in ("lerobot", "both"):
        info = read_info(summary["out"])
        frames = read_frames(summary["out"], columns=["next.success", "next.done", "complementary_info.contact"])
        final = frames["next.success"][frames["next.done"][:, 0]]
        lines.append(f"  LeRobot v3.0 dataset: {info['total_episodes']} episodes, {info['total_frames']} frames, "
                     f"fps {info['fps']}, success at the last step {final.mean():.1%}, "
                     f"frames with gripper-object contact {frames['complementary_info.contact'].mean():.1%}")
        lines.append("  features: " + ", ".join(k for k in info["features"]))
        lines.append(f"  load it: LeRobotDataset('kaoffline/{Path(summary['out']).name}', root={json.dumps(summary['out'])})")
    for path in summary["paths"]:
        if path.endswith("mcap"):
            lines.append(f"  MCAP recording (opens in Foxglove): {path}")
    return "\n".join(lines)
