"""The LeRobot v3.0 folder: its paths, and the schema and metadata of each file as LeRobot 0.6's own
writer (`LeRobotDataset.create` + `add_frame`/`save_episode` + `finalize`) gives them for the same
features, restated so that writing never imports torch or pandas. `tests/data` checks each file
against a dataset LeRobot writes itself.

- data/chunk-*/file-*.parquet: `get_hf_features_from_features(f).arrow_schema` (Hugging Face
  features in the `huggingface` metadata);
- meta/tasks.parquet: a pandas frame indexed by `task` (`pd.DataFrame.to_parquet`), so the schema
  carries pandas' metadata and LeRobot reads the task strings back as the index;
- meta/episodes/chunk-*/file-*.parquet: `pa.Table.from_pydict` of the episode dicts, no metadata;
- meta/info.json: `create_empty_dataset_info("v3.0", FPS, features, use_videos=False)` plus counts.
"""

from __future__ import annotations

import json
from importlib.metadata import PackageNotFoundError, version

import numpy as np
import pyarrow as pa

from kaoffline.data.arrow import strings, table, to_arrow
from kaoffline.data.schema import FPS, DataError

INFO = "meta/info.json"
STATS = "meta/stats.json"
TASKS = "meta/tasks.parquet"
PROVENANCE = "meta/kaoffline.json"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"

DEFAULT_FEATURES = {
    "timestamp": {"dtype": "float32", "shape": (1,), "names": None},
    "frame_index": {"dtype": "int64", "shape": (1,), "names": None},
    "episode_index": {"dtype": "int64", "shape": (1,), "names": None},
    "index": {"dtype": "int64", "shape": (1,), "names": None},
    "task_index": {"dtype": "int64", "shape": (1,), "names": None},
}


def json_features(features: dict) -> dict:
    """Features as info.json holds them (shapes as lists)."""
    return {k: {**v, "shape": list(v["shape"])} for k, v in features.items()}


def arrow_schema(features: dict[str, dict]) -> pa.Schema:
    """The data files' schema LeRobot 0.6 writes (`get_hf_features_from_features(f).arrow_schema`)."""
    fields, hf = [], {}
    for key, spec in features.items():
        if spec["dtype"] == "video":  # frames in videos/ (kaoffline.data.video), as LeRobot leaves them out
            continue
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
    """LeRobot 0.6's `create_empty_dataset_info("v3.0", FPS, features, use_videos)`, use_videos
    when a feature is a video."""
    return {
        "codebase_version": "v3.0",
        "fps": FPS,
        "features": json_features(features),
        "total_episodes": 0,
        "total_frames": 0,
        "total_tasks": 0,
        "chunks_size": 1000,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH if any(v["dtype"] == "video" for v in features.values()) else None,
        "robot_type": robot_type,
        "splits": {},
    }


def _pandas_version() -> str:
    try:
        return version("pandas")  # the version string without importing pandas
    except PackageNotFoundError:  # LeRobot needs pandas, so only without LeRobot installed
        return "unknown"


def tasks_metadata() -> dict[str, str]:
    """The `pandas` schema metadata `pd.DataFrame({"task_index": ...}, index=pd.Index(tasks,
    name="task")).to_parquet(...)` writes (pyarrow's `construct_metadata`): without it pandas reads
    the tasks back with a RangeIndex, and LeRobot then takes task 0 for the task string (a sample's
    `task` is 0; merging fails with KeyError on the task string; split and delete write task 0)."""
    meta = {
        "index_columns": ["task"],
        "column_indexes": [
            {
                "name": None,
                "field_name": None,
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": {"encoding": "UTF-8"},
            }
        ],
        "columns": [
            {
                "name": "task_index",
                "field_name": "task_index",
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": None},
        ],
        "attributes": {},
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": _pandas_version(),
    }
    return {"pandas": json.dumps(meta)}


def tasks_table(tasks: list[str]) -> pa.Table:
    """meta/tasks.parquet: task_index 0..n-1 and the task strings (the pandas index)."""
    return table(
        {"task_index": to_arrow(np.arange(len(tasks), dtype=np.int64)), "task": strings(tasks)},
        metadata=tasks_metadata(),
    )
