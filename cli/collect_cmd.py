r"""`ka collect`: roll out a behaviour policy into a LeRobot v3 dataset and/or an MCAP recording.

    ka collect --env FetchSlide-v4 --zone far --policy scripted --episodes 200 --seed 0 \
        --out datasets/slide-far --format both --workers 2
"""

from __future__ import annotations

import json
from pathlib import Path


def add_parser(sub) -> None:
    sub.add_parser("collect", help="collect env rollouts into a dataset", description=__doc__, fill=_options)


def _options(p) -> None:
    from kaoffline.collect import CollectConfig
    from kaoffline.settings import add_dataclass_arguments

    add_dataclass_arguments(p, CollectConfig)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args) -> int:
    from kaoffline.collect import CollectConfig, collect
    from kaoffline.settings import config_from_args

    cfg = config_from_args(CollectConfig, args)
    cfg.validate()  # before a worker starts or the folder is made
    summary = collect(cfg, progress=not args.no_progress)
    print(describe(summary))
    return 0


def describe(summary: dict) -> str:
    from kaoffline.data.reader import read_frames, read_info

    lines = [f"wrote {summary['new_episodes']} new episodes ({summary['episodes']} in all) to {summary['out']}"]
    if summary["new_episodes"]:
        lines.append(
            f"  {summary['episodes_per_s']:.1f} episodes/s, success rate of the new episodes "
            f"{summary['new_success_rate']:.1%}"
        )
    if summary["format"] in ("lerobot", "both"):
        info = read_info(summary["out"])
        frames = read_frames(summary["out"], columns=["next.success", "next.done", "complementary_info.contact"])
        final = frames["next.success"][frames["next.done"][:, 0]]
        lines.append(
            f"  LeRobot v3.0 dataset: {info['total_episodes']} episodes, {info['total_frames']} frames, "
            f"fps {info['fps']}, success at the last step {final.mean():.1%}, "
            f"frames with gripper-object contact {frames['complementary_info.contact'].mean():.1%}"
        )
        lines.append("  features: " + ", ".join(k for k in info["features"]))
        lines.append(
            f"  load it: LeRobotDataset('kaoffline/{Path(summary['out']).name}', root={json.dumps(summary['out'])})"
        )
    for path in summary["paths"]:
        if path.endswith("mcap"):
            lines.append(f"  MCAP recording (opens in Foxglove): {path}")
    return "\n".join(lines)
