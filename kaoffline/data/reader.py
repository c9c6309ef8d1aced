"""Reading a LeRobot v3.0 dataset into numpy, without torch or pandas: ours, one LeRobot wrote, or
one LeRobot's dataset tools edited (its merge writes vector features as variable-size lists)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pyarrow as pa

from kaoffline.data.arrow import is_list, list_lengths, read_parquet, to_arrow, to_numpy
from kaoffline.data.layout import DEFAULT_FEATURES, INFO, PROVENANCE
from kaoffline.data.schema import DataError


def _read_json(path: Path, missing: str) -> dict:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise DataError(f"{path}: not found ({missing})") from None
    except json.JSONDecodeError as e:
        raise DataError(f"{path}: not valid JSON ({e})") from None


def read_info(root: Path) -> dict:
    return _read_json(Path(root) / INFO, "expected a LeRobot v3.0 dataset folder")


def read_provenance(root: Path) -> dict:
    return _read_json(Path(root) / PROVENANCE, "not a kaoffline dataset")


def _vectors(col: pa.Array, spec: dict | None, where: Path, name: str) -> np.ndarray:
    """A variable-size list column as (N, width), every list `width` = the feature's size long."""
    lengths = list_lengths(col)
    width = int(np.prod(spec["shape"])) if spec else int(lengths[0]) if len(lengths) else 0
    if col.null_count or (lengths != width).any():
        raise DataError(f"{where}: column {name!r} holds lists of lengths {sorted(set(lengths.tolist()))}"
                        f"{' and nulls' if col.null_count else ''}; expected {width} values in each")
    return to_numpy(col).reshape(len(col), width)


def read_frames(root: Path, columns: list[str] | None = None) -> dict[str, np.ndarray]:
    """Every frame of the episodes info.json counts, as numpy arrays (N, ...), in index order."""
    root = Path(root)
    info = read_info(root)
    files = sorted((root / "data").glob("*/*.parquet"))
    if not files:
        raise DataError(f"{root / 'data'}: no parquet files (expected data/chunk-*/file-*.parquet)")
    table = pa.concat_tables([read_parquet(f, columns and [*columns, "index", "episode_index"]) for f in files])
    # numpy, not pyarrow.compute: its functions convert Python scalars through pandas' import
    order = np.argsort(to_numpy(table["index"]), kind="stable")
    order = order[to_numpy(table["episode_index"])[order] < info["total_episodes"]]
    table = table.take(to_arrow(order))
    out = {}
    for name in table.column_names:
        col = table.column(name).combine_chunks()
        if pa.types.is_fixed_size_list(col.type):
            out[name] = to_numpy(col).reshape(len(col), col.type.list_size)
        elif is_list(col.type):  # pandas' to_parquet (LeRobot's merge) writes vectors so
            out[name] = _vectors(col, info["features"].get(name), root / "data", name)
        else:
            out[name] = to_numpy(col).reshape(len(col), 1)
            if name in DEFAULT_FEATURES and name != "timestamp":
                out[name] = out[name][:, 0]
    return out


def dataset_fingerprint(root: Path) -> str:
    """sha256 over a dataset's files, names and bytes: a LeRobot folder's parquet and JSON files
    (not a `mcap/` copy inside it), a folder of MCAP files, or one file."""
    root = Path(root)
    if root.is_file():
        files, base = [root], root.parent
    elif (root / "meta").exists():
        files, base = [f for f in sorted(root.rglob("*")) if f.suffix in (".parquet", ".json") and "mcap" not in f.parts], root
    else:
        files, base = sorted(root.glob("*.mcap")), root
    h = hashlib.sha256()
    for f in files:
        h.update(f.relative_to(base).as_posix().encode())
        h.update(f.read_bytes())
    return h.hexdigest()
