"""`ka convert SRC DST`: between LeRobot datasets, MCAP recordings and Minari datasets.

ka convert datasets/push datasets/push.mcap        # one MCAP file
ka convert datasets/push.mcap datasets/push-again  # back to LeRobot, value for value
ka convert datasets/push ~/.minari/datasets/kaoffline/push-v0 --to minari   # minari.load_dataset("kaoffline/push-v0")
ka convert ~/.minari/datasets/kaoffline/push-v0 datasets/push-again         # back to LeRobot, value for value

The Minari dataset: dict observations (observation, achieved_goal, desired_goal), the sparse
rewards, truncations at the time limit, and the other columns (success, contact, the state at
reset, each annotation variant's key action and reassigned rewards) in `infos` (docs/datasets.md).
"""

from __future__ import annotations


def add_parser(sub) -> None:
    from kaoffline.data.convert import FORMATS
    from kaoffline.data.minari_io import STORAGES

    p = sub.add_parser("convert", help="convert between LeRobot, MCAP and Minari", description=__doc__)
    p.add_argument("src", help="a LeRobot dataset folder, an MCAP recording or a Minari dataset folder")
    p.add_argument("dst", help="the converted copy to write (must not exist)")
    p.add_argument(
        "--to",
        choices=FORMATS,
        help="the format to write (default: LeRobot from MCAP or Minari; MCAP from LeRobot)",
    )
    p.add_argument(
        "--dataset-id",
        help="--to minari: Minari's (namespace/)name-vN (default: kaoffline/<DST's name>, -v0 unless it has a version)",
    )
    p.add_argument(
        "--storage",
        choices=STORAGES,
        help="--to minari: Minari's storage (default: arrow; hdf5 needs h5py)",
    )


def run(args) -> int:
    from kaoffline.data import convert

    r = convert(args.src, args.dst, to=args.to, dataset_id=args.dataset_id, storage=args.storage)
    extra = f" (Minari dataset id {r['dataset_id']})" if "dataset_id" in r else ""
    print(f"converted {r['episodes']} episodes {r['from']} -> {r['to']}: {r['out']}{extra}")
    return 0
