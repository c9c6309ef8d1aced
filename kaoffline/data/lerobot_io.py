"""LeRobot v3.0 datasets: a bulk, crash-safe writer and a fast reader.

The writer produces what `LeRobotDataset(repo_id, root=DIR)` loads: `data/chunk-000/file-NNN.parquet`
(one row group per episode), `meta/episodes/chunk-000/file-NNN.parquet` with per-episode stats,
`meta/info.json`, `meta/stats.json`, `meta/tasks.parquet`, plus our `meta/kaoffline.json`.
LeRobot's own `add_frame`/`save_episode` path validates and converts frame by frame (~10 episodes/s
here); this writes whole batches of episodes with pyarrow. The parquet schema (with its Hugging Face
features metadata), the info.json template and the stats aggregation are LeRobot 0.6's, restated
here so that collecting never imports torch; `tests/data` checks each against LeRobot's own.

Crash safety: each `append` writes files under temporary names and renames them into place:
data, then the episode index, then info.json (the commit point), then stats. LeRobot counts
episodes from info.json, so a kill at any point leaves a dataset that loads with every episode
of the committed appends; `open_for_append` removes the files of an append that info.json
never committed and re-aggregates stats from the episode index.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from kaoffline.data.schema import FPS, TASK, DataError

QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
PROVENANCE = "meta/kaoffline.json"
DEFAULT_FEATURES = {
    "timestamp": {"dtype": "float32", "shape": (1,), "names": None},
    "frame_index": {"dtype": "int64", "shape": (1,), "names": None},
    "episode_index": {"dtype": "int64", "shape": (1,), "names": None},
    "index": {"dtype": "int64", "shape": (1,), "names": None},
    "task_index": {"dtype": "int64", "shape": (1,), "names": None},
}


ROW_GROUP_FRAMES = 4096


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def write_json_atomic(path: Path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    _atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=False) + "\n").encode())


def _write_parquet_atomic(table: pa.Table, path: Path, row_group_sizes: list[int] | None = None) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")  # not *.parquet: LeRobot's glob never sees it
    # no dictionary encoding: float columns never repeat, and trying costs more than the write
    writer = pq.ParquetWriter(str(tmp), table.schema, compression="snappy", use_dictionary=False)
    try:
        start = 0
        for size in row_group_sizes or [table.num_rows]:
            writer.write_table(table.slice(start, size))
            start += size
    finally:
        writer.close()
    os.replace(tmp, path)


def _read_parquet(path: Path, columns: list[str] | None = None) -> pa.Table:
    # not pq.read_table: that goes through pyarrow.dataset, whose import pulls in pandas (~0.7 s)
    return pq.ParquetFile(path).read(columns=columns)


def row_groups(lengths: list[int], frames: int = ROW_GROUP_FRAMES) -> list[int]:
    """Row-group sizes of whole episodes, each about `frames` frames: one group per episode (what
    LeRobot's own writer gives) costs 4x in writing and reading 50-step episodes."""
    sizes, current = [], 0
    for n in lengths:
        current += n
        if current >= frames:
            sizes.append(current)
            current = 0
    return sizes + [current] if current else sizes


def episode_stats(values: np.ndarray) -> dict[str, np.ndarray]:
    """LeRobot-style stats per episode for values (E, T, D): each (E, D), count (E, 1)."""
    v = np.sort(values.astype(np.float64), axis=1)
    t_len = v.shape[1]
    stats = {"min": v[:, 0], "max": v[:, -1], "mean": v.mean(axis=1), "std": v.std(axis=1),
             "count": np.full((len(v), 1), t_len, dtype=np.int64)}
    for q in QUANTILES:  # numpy's default ("linear") quantile, on the sorted values
        pos = q * (t_len - 1)
        lo = int(np.floor(pos))
        hi = min(lo + 1, t_len - 1)
        stats[f"q{int(q * 100):02d}"] = v[:, lo] + (v[:, hi] - v[:, lo]) * (pos - lo)
    return stats


def _table(columns: dict[str, pa.Array]) -> pa.Table:
    # not pa.table(dict): that probes for a pandas DataFrame and imports pandas (~1.5 s)
    return pa.Table.from_arrays(list(columns.values()), names=list(columns))


def _arrow(values: np.ndarray) -> pa.Array:
    """A flat numeric or bool numpy array as an Arrow array over the same bytes.

    Not pa.array: its first call probes for pandas types and imports pandas (~0.5 s a process)."""
    values = np.ascontiguousarray(values).reshape(-1)
    if values.dtype == np.bool_:
        return pa.Array.from_buffers(pa.bool_(), len(values), [None, pa.py_buffer(np.packbits(values, bitorder="little"))])
    return pa.Array.from_buffers(pa.from_numpy_dtype(values.dtype), len(values), [None, pa.py_buffer(values)])


_NUMPY_TYPES = {pa.float32(): np.float32, pa.float64(): np.float64, pa.int64(): np.int64, pa.int32(): np.int32,
                pa.int16(): np.int16, pa.int8(): np.int8, pa.uint8(): np.uint8}


def _numpy(col: pa.Array | pa.ChunkedArray) -> np.ndarray:
    """A null-free numeric or bool Arrow column as a flat numpy array (fixed-size lists flattened).

    Not to_numpy: like pa.array, it imports pandas on first use."""
    if isinstance(col, pa.ChunkedArray):
        col = col.combine_chunks()
    if pa.types.is_fixed_size_list(col.type):
        return _numpy(col.flatten())
    if col.null_count or not (pa.types.is_boolean(col.type) or col.type in _NUMPY_TYPES):
        return col.to_numpy(zero_copy_only=False)
    if pa.types.is_boolean(col.type):
        bits = np.frombuffer(col.buffers()[1], np.uint8)
        return np.unpackbits(bits, count=col.offset + len(col), bitorder="little")[col.offset:].astype(bool)
    dtype = np.dtype(_NUMPY_TYPES[col.type])
    return np.frombuffer(col.buffers()[1], dtype, count=len(col), offset=col.offset * dtype.itemsize)


def _strings(items: list[str]) -> pa.Array:
    data = [x.encode() for x in items]
    offsets = np.concatenate([[0], np.cumsum([len(b) for b in data])]).astype(np.int32)
    return pa.Array.from_buffers(pa.string(), len(items), [None, pa.py_buffer(offsets), pa.py_buffer(b"".join(data))])


def _column(values: np.ndarray, spec: dict) -> pa.Array:
    flat = _arrow(values.astype(np.dtype(spec["dtype"]), copy=False))
    if tuple(spec["shape"]) == (1,):
        return flat
    return pa.FixedSizeListArray.from_arrays(flat, int(np.prod(spec["shape"])))


def _list_column(values: np.ndarray) -> pa.Array:
    """(E, D) -> list<element> column (the layout LeRobot's episode index uses)."""
    e, d = values.shape
    return pa.ListArray.from_arrays(_arrow(np.arange(0, (e + 1) * d, d, dtype=np.int32)), _arrow(values))


class LeRobotWriter:
    """Appends batches of episodes to a LeRobot v3.0 dataset at `root`."""

    def __init__(self, root: Path, features: dict[str, dict], repo_id: str, meta: dict, robot_type: str | None = None):
        self.root = Path(root)
        self.repo_id = repo_id
        self.features = {**features, **DEFAULT_FEATURES}
        self.user_features = features
        self.meta = meta
        self.robot_type = robot_type
        self.total_episodes = 0
        self.total_frames = 0
        self.next_file = 0
        self.stats: dict | None = None
        self.schema = arrow_schema(self.features)

    # -- opening ------------------------------------------------------------------------------
    @classmethod
    def open_for_append(cls, root: Path, features: dict[str, dict], repo_id: str, meta: dict) -> LeRobotWriter:
        """Continue an existing dataset from what info.json commits; later files are removed."""
        root = Path(root)
        info = json.loads((root / "meta/info.json").read_text())
        w = cls(root, features, repo_id, meta, info.get("robot_type"))
        w.total_episodes, w.total_frames = info["total_episodes"], info["total_frames"]
        kept, per_episode = set(), []
        for f in sorted((root / "meta/episodes").glob("*/*.parquet")):
            t = _read_parquet(f)
            if _numpy(t["episode_index"]).max() >= w.total_episodes:
                f.unlink()  # an append killed before info.json committed it
                continue
            kept.update(t["data/file_index"].to_pylist())
            per_episode.append(t)
        for f in sorted((root / "data").glob("*/*.parquet")):
            if int(f.stem.split("-")[1]) not in kept:
                f.unlink()
        w.next_file = max(kept) + 1 if kept else 0
        w.stats = _stats_from_episode_index(pa.concat_tables(per_episode), w.features) if per_episode else None
        return w

    # -- writing ------------------------------------------------------------------------------
    def append(self, episodes: list[dict[str, np.ndarray]]) -> None:
        """Write `episodes` (each a dict of (T, ...) arrays of `features`) as one data file."""
        if not episodes:
            return
        lengths = [len(next(iter(ep.values()))) for ep in episodes]
        n = sum(lengths)
        cols = {k: np.concatenate([ep[k] for ep in episodes]) for k in self.user_features}
        ep_index = np.repeat(np.arange(self.total_episodes, self.total_episodes + len(episodes)), lengths)
        frame_index = np.concatenate([np.arange(t) for t in lengths])
        cols["timestamp"] = (frame_index / FPS).astype(np.float32)
        cols["frame_index"] = frame_index.astype(np.int64)
        cols["episode_index"] = ep_index.astype(np.int64)
        cols["index"] = np.arange(self.total_frames, self.total_frames + n, dtype=np.int64)
        cols["task_index"] = np.zeros(n, dtype=np.int64)
        table = pa.Table.from_arrays([_column(cols[k], self.features[k]) for k in self.schema.names], schema=self.schema)

        file_index = self.next_file
        first_write = not (self.root / "meta/info.json").exists()
        target = self.root
        if first_write:  # build the whole first version elsewhere, then one rename
            target = self.root.with_name(f".{self.root.name}.creating")
            shutil.rmtree(target, ignore_errors=True)
        _write_parquet_atomic(table, target / f"data/chunk-000/file-{file_index:03d}.parquet", row_groups(lengths))
        batch_stats = self._episode_index(episodes, lengths, cols, file_index, target)
        self.stats = batch_stats if self.stats is None else _aggregate([self.stats, batch_stats])
        self.total_episodes += len(episodes)
        self.total_frames += n
        self.next_file += 1
        if first_write:
            _write_parquet_atomic(_table({"task_index": _arrow(np.zeros(1, np.int64)), "task": _strings([TASK])}),
                                  target / "meta/tasks.parquet")
            write_json_atomic(target / PROVENANCE, self.meta)
        write_json_atomic(target / "meta/info.json", self._info())  # the commit point of this append
        write_json_atomic(target / "meta/stats.json", _serialise(self.stats))
        from kaoffline.data.card import write_card

        write_card(target, self.repo_id)  # the card follows every write
        if first_write:
            if self.root.exists():
                self.root.rmdir()  # an empty folder the user made; anything else was refused earlier
            os.replace(target, self.root)

    def _episode_index(self, episodes, lengths, cols, file_index, target) -> dict:
        e = len(episodes)
        starts = self.total_frames + np.concatenate([[0], np.cumsum(lengths)[:-1]])
        columns = {
            "episode_index": _arrow(np.arange(self.total_episodes, self.total_episodes + e, dtype=np.int64)),
            "tasks": pa.ListArray.from_arrays(_arrow(np.arange(e + 1, dtype=np.int32)), _strings([TASK] * e)),
            "length": _arrow(np.array(lengths, dtype=np.int64)),
            "data/chunk_index": _arrow(np.zeros(e, dtype=np.int64)),
            "data/file_index": _arrow(np.full(e, file_index, dtype=np.int64)),
            "dataset_from_index": _arrow(starts.astype(np.int64)),
            "dataset_to_index": _arrow((starts + np.asarray(lengths)).astype(np.int64)),
        }
        batch_stats = {}
        same_length = len(set(lengths)) == 1
        for key in self.features:
            per_ep = self._per_episode_stats(cols[key], lengths, same_length)
            for stat, values in per_ep.items():
                columns[f"stats/{key}/{stat}"] = _list_column(values)
            batch_stats[key] = _aggregate_rows(per_ep)
        columns["meta/episodes/chunk_index"] = _arrow(np.zeros(e, dtype=np.int64))
        columns["meta/episodes/file_index"] = _arrow(np.full(e, file_index, dtype=np.int64))
        _write_parquet_atomic(_table(columns), target / f"meta/episodes/chunk-000/file-{file_index:03d}.parquet")
        return batch_stats

    @staticmethod
    def _per_episode_stats(values: np.ndarray, lengths: list[int], same_length: bool) -> dict[str, np.ndarray]:
        values = values.reshape(len(values), -1)
        if same_length:
            return episode_stats(values.reshape(len(lengths), lengths[0], -1))
        parts = np.split(values, np.cumsum(lengths)[:-1])
        rows = [episode_stats(p[None]) for p in parts]
        return {k: np.concatenate([r[k] for r in rows]) for k in rows[0]}

    def _info(self) -> dict:
        info = empty_info(self.features, self.robot_type)
        info.update(total_episodes=self.total_episodes, total_frames=self.total_frames, total_tasks=1,
                    splits={"train": f"0:{self.total_episodes}"})
        return info


def _json_features(features: dict) -> dict:
    return {k: {**v, "shape": list(v["shape"])} for k, v in features.items()}


def arrow_schema(features: dict[str, dict]) -> pa.Schema:
    """The parquet schema LeRobot 0.6 writes (`get_hf_features_from_features(f).arrow_schema`)."""
    fields, hf = [], {}
    for key, spec in features.items():
        value = {"dtype": spec["dtype"], "_type": "Value"}
        arrow = pa.from_numpy_dtype(np.dtype(spec["dtype"]))
        if tuple(spec["shape"]) == (1,):
            fields.append(pa.field(key, arrow))
            hf[key] = value
        elif len(spec["shape"]) == 1:
            fields.append(pa.field(key, pa.list_(arrow, spec["shape"][0])))
            hf[key] = {"feature": value, "length": spec["shape"][0], "_type": "List"}
        else:
            raise DataError(f"feature {key!r}: shape {spec['shape']} not supported (expected (n,))")
    return pa.schema(fields, metadata={"huggingface": json.dumps({"info": {"features": hf}})})


def empty_info(features: dict[str, dict], robot_type: str | None = None) -> dict:
    """LeRobot 0.6's `create_empty_dataset_info("v3.0", FPS, features, use_videos=False)`."""
    return {"codebase_version": "v3.0", "fps": FPS, "features": _json_features(features), "total_episodes": 0,
            "total_frames": 0, "total_tasks": 0, "chunks_size": 1000, "data_files_size_in_mb": 100,
            "video_files_size_in_mb": 200, "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
            "video_path": None, "robot_type": robot_type, "splits": {}}


def _aggregate_rows(per_ep: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """LeRobot 0.6's `aggregate_feature_stats` over stacked stats (N, ...): count-weighted mean,
    pooled variance, min, max, count-weighted quantiles."""
    counts = per_ep["count"].astype(np.float64)
    total = counts.sum(axis=0)
    means = per_ep["mean"]
    w = counts.reshape(counts.shape + (1,) * (means.ndim - counts.ndim))
    mean = (means * w).sum(axis=0) / total
    var = ((per_ep["std"] ** 2 + (means - mean) ** 2) * w).sum(axis=0) / total
    out = {"min": per_ep["min"].min(axis=0), "max": per_ep["max"].max(axis=0), "mean": mean, "std": np.sqrt(var),
           "count": per_ep["count"].sum(axis=0)}
    for q in (k for k in per_ep if k.startswith("q") and k[1:].isdigit()):
        out[q] = (per_ep[q] * w).sum(axis=0) / total
    return out


def _aggregate_feature(rows: list[dict]) -> dict[str, np.ndarray]:
    """`_aggregate_rows` over a list of stats dicts."""
    return _aggregate_rows({k: np.stack([r[k] for r in rows]) for k in rows[0]})


def _aggregate(stats_list: list[dict]) -> dict:
    return {k: _aggregate_feature([s[k] for s in stats_list]) for k in stats_list[0]}


def _stats_from_episode_index(table: pa.Table, features: dict) -> dict:
    """Dataset stats re-aggregated from the per-episode stats of the episode index."""
    out = {}
    for key in features:
        per_ep = {}
        for stat in ("min", "max", "mean", "std", "count", *(f"q{int(q * 100):02d}" for q in QUANTILES)):
            col = table[f"stats/{key}/{stat}"].combine_chunks()
            per_ep[stat] = _numpy(col.flatten()).reshape(len(col), -1)
        out[key] = _aggregate_rows(per_ep)
    return out


def _serialise(stats: dict) -> dict:
    return {k: {s: np.asarray(v).tolist() for s, v in d.items()} for k, d in stats.items()}


# -- reading ------------------------------------------------------------------------------------
def _read_json(path: Path, missing: str) -> dict:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise DataError(f"{path}: not found ({missing})") from None
    except json.JSONDecodeError as e:
        raise DataError(f"{path}: not valid JSON ({e})") from None


def read_info(root: Path) -> dict:
    return _read_json(Path(root) / "meta/info.json", "expected a LeRobot v3.0 dataset folder")


def read_provenance(root: Path) -> dict:
    return _read_json(Path(root) / PROVENANCE, "not a kaoffline dataset")


def read_frames(root: Path, columns: list[str] | None = None) -> dict[str, np.ndarray]:
    """Every frame of the episodes info.json counts, as numpy arrays (N, ...), in index order."""
    root = Path(root)
    info = read_info(root)
    files = sorted((root / "data").glob("*/*.parquet"))
    if not files:
        raise DataError(f"{root / 'data'}: no parquet files (expected data/chunk-*/file-*.parquet)")
    table = pa.concat_tables([_read_parquet(f, columns and [*columns, "index", "episode_index"]) for f in files])
    # numpy, not pyarrow.compute: its functions convert Python scalars through pandas' import
    order = np.argsort(_numpy(table["index"]), kind="stable")
    order = order[_numpy(table["episode_index"])[order] < info["total_episodes"]]
    table = table.take(_arrow(order))
    out = {}
    for name in table.column_names:
        col = table.column(name).combine_chunks()
        if pa.types.is_fixed_size_list(col.type):
            out[name] = _numpy(col).reshape(len(col), col.type.list_size)
        else:
            out[name] = _numpy(col).reshape(len(col), 1)
            if name in DEFAULT_FEATURES and name != "timestamp":
                out[name] = out[name][:, 0]
    return out


def dataset_fingerprint(root: Path) -> str:
    """sha256 over a dataset's files, names and bytes: a LeRobot folder's parquet and JSON files
    (not a `mcap/` copy inside it), a folder of MCAP files, or one file."""
    import hashlib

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


def split_episodes(frames: dict[str, np.ndarray], keys) -> list[dict[str, np.ndarray]]:
    """Frames (N, ...) with `episode_index` -> one dict of arrays per episode."""
    ep = frames["episode_index"]
    bounds = np.flatnonzero(np.diff(ep)) + 1
    idx = np.split(np.arange(len(ep)), bounds)
    return [{k: frames[k][i] for k in keys} for i in idx]


def episodes_array(frames: dict[str, np.ndarray], where: str = "dataset") -> dict[str, np.ndarray]:
    """Frames (N, ...) sorted by episode -> (E, T, ...) arrays; every episode must have one length."""
    counts = np.bincount(frames["episode_index"] - frames["episode_index"].min())
    counts = counts[counts > 0]
    if len(set(counts.tolist())) != 1:
        raise DataError(f"{where}: episodes have different lengths {sorted(set(counts.tolist()))}; expected one length")
    t_len = int(counts[0])
    return {k: v.reshape(len(v) // t_len, t_len, *v.shape[1:]) for k, v in frames.items()}


def stack_episodes(episodes: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The inverse of `split_episodes`: frames (N, ...) with `episode_index` 0..E-1."""
    frames = {k: np.concatenate([e[k] for e in episodes]) for k in episodes[0]}
    frames["episode_index"] = np.repeat(np.arange(len(episodes)), [len(next(iter(e.values()))) for e in episodes])
    return frames
