"""Reading a LeRobot v3.0 dataset into numpy, without torch or pandas: ours, one LeRobot wrote, or
one LeRobot's dataset tools edited (its merge writes vector features as variable-size lists).

Every file is checked before its values are used (`kaoffline.data.validate`): info.json's
features and counts, the episode index against info.json, each data file's columns and types
against the features, the data rows against the episode index, the contract's value ranges, and
that stats.json and tasks.parquet are what LeRobot reads. A failure is one DataError line naming
the file, the field and what was expected.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pyarrow as pa

from kaoffline.data.arrow import is_list, list_lengths, to_arrow, to_numpy
from kaoffline.data.layout import DEFAULT_FEATURES, INFO, PROVENANCE, STATS, TASKS
from kaoffline.data.provenance import CARRIER, not_ours, provenance_from_info
from kaoffline.data.schema import DataError
from kaoffline.data.validate import (
    INT_COLUMN,
    check_columns,
    check_values,
    feature_type,
    field,
    is_type,
    open_parquet,
    read_json,
    read_parquet_table,
    read_table,
)
from kaoffline.data.video import check_video_feature, frame_features

# the dtypes a feature may have: those numpy and Arrow share without conversion
DTYPES = ("float32", "float64", "int64", "int32", "int16", "int8", "uint8", "bool")
EPISODE_COLUMNS = ("episode_index", "length", "dataset_from_index", "dataset_to_index")
# meta/kaoffline.json: the types of the fields its readers use, where present (a dataset written
# with `LeRobotWriter(meta={...})` holds only what its writer put there)
PROVENANCE_FIELDS = {
    "schema": str,
    "kind": str,
    "env_id": str,
    "env_version": str,
    "zone": str,
    "seed": (int, list),  # a list: the seeds of the datasets a merge was made of
    "observation_dim": int,
    "episode_length": int,
    "behaviour_policy": dict,
    "packages": dict,
    "reach_threshold": dict,
    "annotation": dict,
    "rebuilt_from": (str, list),  # "meta/info.json", or the sources of `ka card DIR --from`
    "not_carried": list,
}
ANNOTATION_FIELDS = {
    "strategy": str,
    "variants": list,
    "horizon": int,
    "r_s": float,
    "r_f": float,
    "threshold": float,
    "distribution_length": int,
    "offset_length": (int, type(None)),
    "min_nominations": int,
    "predictor": dict,
    "source": dict,
    "summary": dict,
}
# the nested fields the dataset card shows (kaoffline.data.card), where present
NESTED_FIELDS = {
    "behaviour_policy": {"spec": str, "name": str, "noise_std": float, "random_eps": float},
    "annotation.predictor": {"path": str, "sha256": str},
    "annotation.source": {"path": str, "fingerprint": str},
}
SUMMARY_FIELDS = {
    "successful_episodes": int,
    "key_actions": int,
    "successful_from_start": int,
    "key_action_accuracy": dict,
}
ACCURACY_FIELDS = {
    "episodes": int,
    "tolerance_steps": int,
    "within_tolerance": int,
    "within_contact_span": int,
    "accuracy": (float, type(None)),
    "span_accuracy": (float, type(None)),
}


def read_info(root: Path) -> dict:
    """meta/info.json, checked: features {name: {dtype, shape}} with LeRobot's default features,
    total_episodes / total_frames counts, fps."""
    path = Path(root) / INFO
    info = read_json(path, dict, missing="expected a LeRobot v3.0 dataset folder")
    check_info(info, path)
    return info


def check_info(info: dict, path: Path) -> None:
    version = field(info, "codebase_version", str, path)
    if not version.startswith("v3."):
        raise DataError(f"{path}: field 'codebase_version' is {version!r}, expected 'v3.0' (a LeRobot v3 dataset)")
    features = field(info, "features", dict, path)
    for name, spec in features.items():
        key = f"features.{name}"
        if not isinstance(spec, dict):
            field({key: spec}, key, dict, path)
        dtype = field(spec, "dtype", str, path, name=f"{key}.dtype")
        if dtype == "video" and name.startswith("observation.images."):  # frames in videos/ (kaoffline.data.video)
            check_video_feature(spec, path, key)
            continue
        if dtype not in DTYPES:  # a video is a camera's: observation.images.<camera>, never a vector of ours
            raise DataError(f"{path}: field '{key}.dtype' is {dtype!r}, expected one of {', '.join(DTYPES)}")
        shape = field(spec, "shape", list, path, name=f"{key}.shape")
        if len(shape) != 1 or not all(isinstance(n, int) and not isinstance(n, bool) and n >= 1 for n in shape):
            raise DataError(f"{path}: field '{key}.shape' is {shape}, expected [n] with n >= 1 (a vector feature)")
    for name, spec in DEFAULT_FEATURES.items():
        if name not in features:
            raise DataError(f"{path}: no feature {name!r} (every LeRobot dataset has {', '.join(DEFAULT_FEATURES)})")
        if features[name]["dtype"] != spec["dtype"] or tuple(features[name]["shape"]) != spec["shape"]:
            raise DataError(
                f"{path}: feature {name!r} is {features[name]['dtype']} {features[name]['shape']}, "
                f"expected {spec['dtype']} {list(spec['shape'])}"
            )
    episodes = field(info, "total_episodes", int, path, minimum=0)
    frames = field(info, "total_frames", int, path, minimum=0)
    if frames < episodes:
        raise DataError(
            f"{path}: total_frames is {frames}, fewer than total_episodes {episodes} (an episode has at least one frame)"
        )
    fps = field(info, "fps", float, path)
    if not fps > 0:
        raise DataError(f"{path}: field 'fps' is {fps}, expected a positive number")
    field(info, "total_tasks", int, path, optional=True, minimum=0)


def read_provenance(root: Path, shown: bool = True) -> dict:
    """meta/kaoffline.json: an object whose fields kaoffline reads have their types; `shown`: the
    fields the dataset card shows too (a writer's own card shows the provenance it was given as given).
    Without the file (LeRobot's dataset tools drop it), what meta/info.json carries of it
    (`kaoffline.data.provenance`), marked `"rebuilt_from": "meta/info.json"`."""
    path = Path(root) / PROVENANCE
    if not path.exists() and (Path(root) / INFO).is_file():
        meta = provenance_from_info(root, read_info(root))
        if meta is None:
            raise not_ours(root)
        path = Path(root) / INFO
        for key, types in PROVENANCE_FIELDS.items():
            field(meta, key, types, path, optional=True, name=f"features.{CARRIER}.info.kaoffline.{key}")
    else:
        meta = read_json(path, dict, optional=PROVENANCE_FIELDS, missing="not a kaoffline dataset")
    ann = meta.get("annotation")
    if ann is not None:
        for key, types in ANNOTATION_FIELDS.items():
            field(ann, key, types, path, optional=True, name=f"annotation.{key}")
        variants = ann.get("variants", [])
        if not all(isinstance(v, str) for v in variants):
            raise DataError(f"{path}: field 'annotation.variants' is {variants}, expected a list of goal variant names")
    if shown:
        _check_shown(meta, path)
    return meta


def _check_shown(meta: dict, path: Path) -> None:
    """The fields the dataset card shows have their types (a reader's card: no `True m` threshold)."""
    field(meta, "repo_id", str, path, optional=True)
    threshold = meta.get("distance_threshold", 1.0)
    if not is_type(threshold, float) or not threshold > 0:
        raise DataError(
            f"{path}: field 'distance_threshold' (the success radius) is {threshold!r}, expected a positive number"
        )
    for where, spec in NESTED_FIELDS.items():
        obj = meta
        for key in where.split("."):
            obj = obj.get(key, {})
        _check_fields(obj, spec, path, where)
    for v, s in meta.get("annotation", {}).get("summary", {}).items():
        name = f"annotation.summary.{v}"
        field({name: s}, name, dict, path)
        _check_fields(s, SUMMARY_FIELDS, path, name, required=("successful_episodes", "key_actions"))
        acc = s.get("key_action_accuracy")
        if acc:  # the card shows the rates with the counts behind them
            rates = (
                ("episodes", "tolerance_steps", "accuracy", "span_accuracy") if acc.get("accuracy") is not None else ()
            )
            _check_fields(acc, ACCURACY_FIELDS, path, f"{name}.key_action_accuracy", required=rates)
            if rates and acc["span_accuracy"] is None:
                field(acc, "span_accuracy", float, path, name=f"{name}.key_action_accuracy.span_accuracy")


def _check_fields(obj: dict, spec: dict, path: Path, prefix: str, required: tuple = ()) -> None:
    for key, types in spec.items():
        field(obj, key, types, path, optional=key not in required, name=f"{prefix}.{key}")


def read_stats(root: Path, info: dict) -> dict:
    """meta/stats.json: {feature: {stat: number or list}} for features of info.json (what LeRobot loads)."""
    path = Path(root) / STATS
    stats = read_json(path, dict, missing="every LeRobot dataset has one")
    for name, entry in stats.items():
        if name not in info["features"]:
            raise DataError(f"{path}: statistics of {name!r}, which is not a feature of {INFO}")
        if not isinstance(entry, dict):
            field({name: entry}, name, dict, path)
        for stat, value in entry.items():
            if not isinstance(value, (list, int, float)) or isinstance(value, bool):
                field({f"{name}.{stat}": value}, f"{name}.{stat}", (list, float), path)
    return stats


def check_tasks(root: Path) -> None:
    """meta/tasks.parquet is a readable parquet file with LeRobot's task_index column."""
    path = Path(root) / TASKS
    check_columns(path, open_parquet(path).schema_arrow, {"task_index": INT_COLUMN})


def read_episode_index(root: Path, info: dict) -> dict[str, np.ndarray]:
    """The episode index (meta/episodes/*/*.parquet) of the episodes info.json counts, checked:
    episode_index 0..E-1 once each, lengths >= 1, [dataset_from_index, dataset_to_index) contiguous
    from 0 to total_frames. Rows of later episodes (an append that info.json never committed) are
    left out, as LeRobot leaves them out."""
    root = Path(root)
    n, total = info["total_episodes"], info["total_frames"]
    files = sorted((root / "meta/episodes").glob("*/*.parquet"))
    if not files:
        if n:
            raise DataError(
                f"{root / 'meta/episodes'}: no parquet files (expected meta/episodes/chunk-*/file-*.parquet "
                f"indexing the {n} episodes of {INFO})"
            )
        return {k: np.zeros(0, np.int64) for k in EPISODE_COLUMNS} | {"file": np.zeros(0, np.int64)}
    cols = {k: [] for k in EPISODE_COLUMNS}
    file_of = []
    for i, f in enumerate(files):
        t = read_parquet_table(f, list(EPISODE_COLUMNS), {k: INT_COLUMN for k in EPISODE_COLUMNS})
        for k in EPISODE_COLUMNS:
            if t[k].null_count:
                raise DataError(f"{f}: column {k!r} holds nulls, expected an integer for every episode")
            cols[k].append(to_numpy(t[k]).astype(np.int64))
        file_of.append(np.full(t.num_rows, i))
    ep = {k: np.concatenate(v) for k, v in cols.items()}
    file_of = np.concatenate(file_of)
    keep = ep["episode_index"] < n
    ids = ep["episode_index"][keep]
    where = root / "meta/episodes"
    if (ids < 0).any():
        raise DataError(
            f"{files[file_of[keep][np.argmax(ids < 0)]]}: column 'episode_index' holds {ids.min()}, expected 0..{n - 1}"
        )
    counts = np.bincount(ids, minlength=n)
    if (counts != 1).any():
        e = int(np.argmax(counts != 1))
        raise DataError(
            f"{where}: column 'episode_index' holds episode {e} {counts[e]} times, expected each of "
            f"0..{n - 1} ({INFO} total_episodes {n}) once"
        )
    order = np.argsort(ids, kind="stable")
    out = {k: v[keep][order] for k, v in ep.items()}
    out["file"] = file_of[keep][order]
    length, start, stop = out["length"], out["dataset_from_index"], out["dataset_to_index"]

    def fail(e: int, what: str):
        raise DataError(f"{files[out['file'][e]]}: episode {e} {what}")

    if (length < 1).any():
        e = int(np.argmax(length < 1))
        fail(e, f"has length {length[e]}, expected at least 1")
    if (stop - start != length).any():
        e = int(np.argmax(stop - start != length))
        fail(e, f"spans dataset_from_index {start[e]} to dataset_to_index {stop[e]}, but its length is {length[e]}")
    expected_start = np.concatenate([[0], stop[:-1]])
    if (start != expected_start).any():
        e = int(np.argmax(start != expected_start))
        fail(
            e,
            f"starts at dataset_from_index {start[e]}, expected {expected_start[e]} (where episode {e - 1} ends)"
            if e
            else f"starts at dataset_from_index {start[e]}, expected 0",
        )
    if n and stop[-1] != total:
        raise DataError(f"{where}: the episodes end at dataset_to_index {stop[-1]}, but {INFO} total_frames is {total}")
    return out


def _vectors(col: pa.Array, spec: dict | None, where: Path, name: str) -> np.ndarray:
    """A variable-size list column as (N, width), every list `width` = the feature's size long."""
    lengths = list_lengths(col)
    width = int(np.prod(spec["shape"])) if spec else int(lengths[0]) if len(lengths) else 0
    if col.null_count or (lengths != width).any():
        raise DataError(
            f"{where}: column {name!r} holds lists of lengths {sorted(set(lengths.tolist()))}"
            f"{' and nulls' if col.null_count else ''}; expected {width} values in each"
        )
    return to_numpy(col).reshape(len(col), width)


def read_frames(root: Path, columns: list[str] | None = None) -> dict[str, np.ndarray]:  # noqa: C901 (one pass over the files, each check a branch with its own message)
    """Every frame of the episodes info.json counts, as numpy arrays (N, ...), in index order;
    `columns`: those features only (index and episode_index always come along)."""
    root = Path(root)
    info = read_info(root)
    features = frame_features(info["features"])  # the data columns
    n_episodes = info["total_episodes"]
    if columns is not None:
        missing = [c for c in columns if c not in features]
        if missing:
            raise DataError(f"{root / INFO}: no feature {missing[0]!r}")
    names = list(features) if columns is None else list(dict.fromkeys([*columns, "index", "episode_index"]))
    read_stats(root, info)
    check_tasks(root)
    episodes = read_episode_index(root, info)

    files = sorted((root / "data").glob("*/*.parquet"))
    if not files:
        raise DataError(f"{root / 'data'}: no parquet files (expected data/chunk-*/file-*.parquet)")
    types = {k: feature_type(v) for k, v in features.items()}
    tables = []
    for f in files:
        pf = open_parquet(f)
        extra = [c for c in pf.schema_arrow.names if c not in features]
        if extra:
            raise DataError(f"{f}: column {extra[0]!r} is not a feature of {INFO}")
        check_columns(f, pf.schema_arrow, types)  # every feature, from the footer: no data read
        tables.append(read_table(pf, f, names))
    try:
        table = pa.concat_tables(tables)
    except pa.ArrowInvalid as e:
        raise DataError(f"{root / 'data'}: the data files' columns differ ({' '.join(str(e).split())[:120]})") from None
    for name in ("index", "episode_index"):
        if table[name].null_count:
            raise DataError(f"{root / 'data'}: column {name!r} holds nulls")
    file_of = np.repeat(np.arange(len(files)), [t.num_rows for t in tables])
    # numpy, not pyarrow.compute: its functions convert Python scalars through pandas' import
    order = np.argsort(to_numpy(table["index"]), kind="stable")
    order = order[to_numpy(table["episode_index"])[order] < n_episodes]
    table = table.take(to_arrow(order))
    file_of = file_of[order]
    out = {}
    for name in table.column_names:
        col = table.column(name).combine_chunks()
        if col.null_count and not (is_list(col.type) and not pa.types.is_fixed_size_list(col.type)):
            row = int(np.argmax(to_numpy(col.is_null())))
            raise DataError(f"{files[file_of[row]]}: column {name!r} holds nulls, expected a value in every row")
        if is_list(col.type) and col.flatten().null_count:
            raise DataError(f"{root / 'data'}: column {name!r} holds lists with nulls in them, expected numbers")
        if pa.types.is_fixed_size_list(col.type):
            out[name] = to_numpy(col).reshape(len(col), col.type.list_size)
        elif is_list(col.type):  # pandas' to_parquet (LeRobot's merge) writes vectors so
            out[name] = _vectors(col, features.get(name), root / "data", name)
        else:
            out[name] = to_numpy(col).reshape(len(col), 1)
            if name in DEFAULT_FEATURES and name != "timestamp":
                out[name] = out[name][:, 0]
    _check_rows(root, out, episodes, info, files, file_of)
    start = episodes["dataset_from_index"]

    def locate(row: int) -> tuple[Path, str]:
        e = int(out["episode_index"][row])
        return files[file_of[row]], f"episode {e}, frame {int(out['index'][row] - start[e])}"

    check_values(out, root / "data", locate)
    return out


def _check_rows(root: Path, out: dict, episodes: dict, info: dict, files: list[Path], file_of: np.ndarray) -> None:
    """The data rows of the committed episodes are exactly what the episode index says: rows
    0..total_frames-1 in index order, episode e's `length` rows at [dataset_from_index, dataset_to_index)."""
    index, ep = out["index"], out["episode_index"]
    n_frames, data = info["total_frames"], root / "data"
    if len(index) != n_frames:
        raise DataError(
            f"{data}: holds {len(index)} frames of episodes 0..{info['total_episodes'] - 1}, but {INFO} "
            f"total_frames is {n_frames}"
        )
    if (index != np.arange(n_frames)).any():
        row = int(np.argmax(index != np.arange(n_frames)))
        raise DataError(
            f"{files[file_of[row]]}: column 'index' holds {index[row]} where {row} belongs; expected "
            f"each of 0..{n_frames - 1} once"
        )
    if len(ep) and ep.min() < 0:
        row = int(np.argmax(ep < 0))
        raise DataError(
            f"{files[file_of[row]]}: column 'episode_index' holds {ep[row]}, expected 0..{info['total_episodes'] - 1}"
        )
    counts = np.bincount(ep, minlength=info["total_episodes"])
    if (counts != episodes["length"]).any():
        e = int(np.argmax(counts != episodes["length"]))
        raise DataError(
            f"{data}: holds {counts[e]} frames of episode {e}, but its length in meta/episodes is "
            f"{episodes['length'][e]}"
        )
    start, stop = episodes["dataset_from_index"], episodes["dataset_to_index"]
    if len(ep) and ((index < start[ep]) | (index >= stop[ep])).any():
        row = int(np.argmax((index < start[ep]) | (index >= stop[ep])))
        raise DataError(
            f"{files[file_of[row]]}: frame {index[row]} belongs to episode {ep[row]}, whose rows in "
            f"meta/episodes are {start[ep[row]]}..{stop[ep[row]] - 1}"
        )
    if "frame_index" in out and (out["frame_index"] != index - start[ep]).any():
        row = int(np.argmax(out["frame_index"] != index - start[ep]))
        raise DataError(
            f"{files[file_of[row]]}: column 'frame_index' holds {out['frame_index'][row]} at frame "
            f"{index[row] - start[ep[row]]} of episode {ep[row]}"
        )
    tasks = info.get("total_tasks")
    if (
        "task_index" in out
        and tasks is not None
        and len(ep)
        and not 0 <= out["task_index"].min() <= out["task_index"].max() < tasks
    ):
        row = int(np.argmax((out["task_index"] < 0) | (out["task_index"] >= tasks)))
        raise DataError(
            f"{files[file_of[row]]}: column 'task_index' holds {out['task_index'][row]}, expected "
            f"0..{tasks - 1} ({INFO} total_tasks {tasks})"
        )


def dataset_fingerprint(root: Path) -> str:
    """sha256 over a dataset's files, names and bytes: a LeRobot folder's parquet and JSON files
    (not a `mcap/` copy inside it), a folder of MCAP files, or one file."""
    root = Path(root)
    if root.is_file():
        files, base = [root], root.parent
    elif (root / "meta").exists():
        files, base = (
            [f for f in sorted(root.rglob("*")) if f.suffix in (".parquet", ".json") and "mcap" not in f.parts],
            root,
        )
    else:
        files, base = sorted(root.glob("*.mcap")), root
    return _files_digest(files, base)


def _files_digest(files, base: Path) -> str:
    """sha256 over `files` in order, each by its name relative to `base`, then its bytes."""
    h = hashlib.sha256()
    for f in files:
        h.update(f.relative_to(base).as_posix().encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def frames_fingerprint(root: Path) -> str:
    """sha256 over a LeRobot dataset's frames alone (data/**/*.parquet, names and bytes): its
    metadata names the machine's paths (the behaviour policy's), so two checkouts that collect
    the same episodes have the same frames and different metadata."""
    root = Path(root)
    return _files_digest(sorted((root / "data").rglob("*.parquet")), root)
