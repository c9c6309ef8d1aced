"""`ka`: the kaoffline command line.

    ka collect --env FetchPush-v4 --policy scripted --episodes 100 --seed 0 --out datasets/push
    ka convert datasets/push datasets/push-mcap        # LeRobot -> MCAP (and back)
    ka train predictor --dataset datasets/push --out runs/predictor
    ka annotate --dataset datasets/push --predictor runs/predictor --strategy ca1 --out datasets/push-ca1
    ka train policy --env FetchPush-v4 --out runs/push --dataset datasets/push-ca1 --predictor runs/predictor --ca ca1 --her final
    ka eval --policy runs/push --env FetchPush-v4 --episodes 1000 --out runs/push/eval
    ka render datasets/push-ca1 --episodes 0,5 --out renders/push   # videos, the key action marked
    ka reproduce experiments/paper.toml --out runs/paper   # the paper's grid on Ray Tune, resumable

Every command exits non-zero with one line naming what was wrong on bad input.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import warnings

from kaoffline.cli import (
    annotate_cmd,
    collect_cmd,
    convert_cmd,
    eval_cmd,
    render_cmd,
    reproduce_cmd,
    share_cmd,
    train_cmd,
)
from kaoffline.settings import HelpFormatter

COMMANDS = {
    "collect": collect_cmd,
    "convert": convert_cmd,
    "train": train_cmd,
    "annotate": annotate_cmd,
    "eval": eval_cmd,
    "card": share_cmd,
    "push": share_cmd,
    "info": share_cmd,
    "report": share_cmd,
    "reproduce": reproduce_cmd,
    "render": render_cmd,
}


def quiet_third_party(command: str | None) -> None:
    """No video is used: silence torchcodec's FFmpeg warning and the gymnasium-robotics banner.
    Nothing but `ka push` needs the network: the others read datasets offline."""
    if command != "push":
        os.environ.setdefault("HF_HUB_OFFLINE", "1")
    logging.getLogger("lerobot.utils.import_utils").setLevel(logging.ERROR)
    warnings.filterwarnings("ignore", message=".*torchcodec.*")
    warnings.filterwarnings("ignore", module="gymnasium_robotics.*")


class Parser(argparse.ArgumentParser):
    """The `ka` parsers: a bad option is one line (`ka train policy: error: ...`, exit 2) like every
    other bad input, and `--help` shows every default. A subcommand's options may be added when the
    subcommand is used (`fill`): building `ka` then imports no command's library (no torch)."""

    def __init__(self, *args, fill=None, **kw):
        kw.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kw)
        self._fill = fill

    def filled(self) -> Parser:
        if self._fill is not None:
            fill, self._fill = self._fill, None
            fill(self)
        return self

    def parse_known_args(self, args=None, namespace=None):
        self.filled()
        return super().parse_known_args(args, namespace)

    def format_help(self) -> str:
        self.filled()
        return super().format_help()

    def format_usage(self) -> str:
        self.filled()
        return super().format_usage()

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="ka", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    for module in dict.fromkeys(COMMANDS.values()):
        module.add_parsers(sub) if hasattr(module, "add_parsers") else module.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    quiet_third_party(argv[0] if argv else None)
    args = build_parser().parse_args(argv)
    from kaoffline import locks
    from kaoffline.errors import KaError

    locks.set_command(["ka", *argv])  # what a refused second writer of the same folder is told holds it

    prog = " ".join(["ka", args.command] + ([args.what] if args.command == "train" else []))  # as argparse names it
    try:
        return COMMANDS[args.command].run(args) or 0
    except (KaError, OSError) as e:  # OSError: a missing folder, a busy writer (kaoffline.locks)
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: interrupted; what was written is kept (run the same command to continue)", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
