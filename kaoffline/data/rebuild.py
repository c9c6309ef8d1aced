"""`ka card MERGED --from A --from B`: a merged dataset's meta/kaoffline.json rebuilt from its
sources' (kaoffline.data.provenance says what is carried and how the per-run fields merge)."""

from __future__ import annotations

from pathlib import Path

from kaoffline.data.layout import PROVENANCE
from kaoffline.data.provenance import merged_provenance
from kaoffline.data.schema import DataError


def rebuild_provenance(root: Path, sources: list[Path], zone: str | None = None) -> dict:
    """Write meta/kaoffline.json of `root`, which a LeRobot tool merged from `sources` (in order),
    from theirs; refused unless `root` holds exactly their episodes (same lengths and actions)."""
    import numpy as np

    from kaoffline.data.atomic import write_json_atomic
    from kaoffline.data.reader import dataset_fingerprint, read_frames, read_info, read_provenance
    from kaoffline.envs.zones import ZONES

    root, sources = Path(root), [Path(s) for s in sources]
    if zone is not None and zone not in ZONES:
        raise DataError(f"--zone {zone}: expected one of {', '.join(ZONES)}")
    if not sources:
        raise DataError(f"{root}: --from names no source dataset")
    if (root / PROVENANCE).exists() and "rebuilt_from" not in read_provenance(root):
        raise DataError(f"{root / PROVENANCE}: exists; refusing to overwrite a collected provenance")
    meta = merged_provenance([read_provenance(s) for s in sources], sources, zone)
    info = read_info(root)
    frames = read_frames(root, columns=["action"])
    parts = [read_frames(s, columns=["action"]) for s in sources]
    lengths = [np.bincount(p["episode_index"]) for p in parts]
    if info["total_episodes"] != sum(map(len, lengths)) or not np.array_equal(
        np.bincount(frames["episode_index"]), np.concatenate(lengths)
    ):
        raise DataError(
            f"{root}: holds {info['total_episodes']} episodes, not the {sum(map(len, lengths))} of "
            f"{', '.join(map(str, sources))} in that order (--from names the datasets it was merged from)"
        )
    if not np.array_equal(frames["action"], np.concatenate([p["action"] for p in parts])):
        raise DataError(f"{root}: its actions differ from those of {', '.join(map(str, sources))} in that order")
    meta["rebuilt_from"] = [
        {"path": str(s), "episodes": len(n), "fingerprint": dataset_fingerprint(s)} for s, n in zip(sources, lengths)
    ]
    write_json_atomic(root / PROVENANCE, meta)
    return meta
