"""`ka convert SRC DST`: an MCAP recording to a LeRobot dataset, or a LeRobot dataset to MCAP.

ka convert datasets/push datasets/push.mcap        # one MCAP file
ka convert datasets/push.mcap datasets/push-again  # back to LeRobot, value for value
"""

from __future__ import annotations


def add_parser(sub) -> None:
    p = sub.add_parser("convert", help="convert between MCAP and LeRobot", description=__doc__)
    p.add_argument("src", help="a LeRobot dataset folder or an MCAP recording")
    p.add_argument("dst", help="the converted copy to write (must not exist)")


def run(args) -> int:
    from kaoffline.data import convert

    r = convert(args.src, args.dst)
    print(f"converted {r['episodes']} episodes {r['from']} -> {r['to']}: {r['out']}")
    return 0
