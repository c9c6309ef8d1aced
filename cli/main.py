"""`ka`: the kaoffline command line.

    ka collect --env FetchPush-v4 --policy scripted --episodes 100 --seed 0 --out datasets/push
    ka convert datasets/push datasets/push-mcap        # LeRobot -> MCAP (and back)
    ka train predictor --dataset datasets/push --out runs/predictor
    ka annotate --dataset datasets/push --predictor runs/predictor --strategy ca1 --out datasets/push-ca1
    ka train policy --env FetchPush-v4 --out runs/push --dataset datasets/push-ca1 --predictor runs/predictor --ca ca1 --her final
    ka eval --policy runs/push --env FetchPush-v4 --episodes 1000 --out runs/push/eval
    ka reproduce experiments/paper.toml --out runs/paper   # the paper's grid on Ray Tune, resumable

Every command exits non-zero with one line naming what was wrong on bad input.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import warnings

from kaoffline.cli import annotate_cmd, collect_cmd, convert_cmd, eval_cmd, reproduce_cmd, share_cmd, train_cmd

COMMANDS = {"collect": collect_cmd, "convert": convert_cmd, "train": train_cmd, "annotate": annotate_cmd, "eval": eval_cmd,
            "card": share_cmd, "push": share_cmd, "info": share_cmd, "report": share_cmd, "reproduce": reproduce_cmd}


def quiet_third_party(command: str | None) -> None:
    """No video is used: silence torchcodec's FFmpeg warning and the gymnasium-robotics banner.
    Nothing but `ka push` needs the network: the others read datasets offline."""
    if command != "push":
        os.environ.setdefault("HF_HUB_OFFLINE", "1")
    logging.getLogger("lerobot.utils.import_utils").setLevel(logging.ERROR)
    warnings.filterwarnings("ignore", message=".*torchcodec.*")
    warnings.filterwarnings("ignore", module="gymnasium_robotics.*")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ka", description="Rewards-prediction credit assignment, dataset-first.")
    sub = parser.add_subparsers(dest="command", required=True)
    for module in dict.fromkeys(COMMANDS.values()):
        module.add_parsers(sub) if hasattr(module, "add_parsers") else module.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    quiet_third_party(argv[0] if argv else None)
    args = build_parser().parse_args(argv)
    from kaoffline.errors import KaError

    try:
        return COMMANDS[args.command].run(args) or 0
    except KaError as e:
        print(f"ka {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"ka {args.command}: interrupted; what was written is kept (run the same command to continue)", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
