"""LeRobot v3.0 datasets: a bulk, crash-safe writer.

The writer produces what `LeRobotDataset(repo_id, root=DIR)` loads and LeRobot's dataset tools
edit: `data/chunk-000/file-NNN.parquet` (whole episodes per row group), `meta/episodes/chunk-000/
file-NNN.parquet` with per-episode stats, `meta/info.json`, `meta/stats.json`, `meta/tasks.parquet`,
plus our `meta/kaoffline.json` (the part of it LeRobot's tools keep also in info.json's features,
`kaoffline.data.provenance`) and the `README.md` card. LeRobot's own `add_frame`/`save_episode`
path validates and converts frame by frame; this writes whole batches of episodes with pyarrow, in
the schemas of `kaoffline.data.layout`.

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

from kaoffline.data.arrow import feature_column, list_column, read_parquet, strings, table, to_arrow, to_numpy
from kaoffline.data.atomic import write_json_atomic, write_parquet_atomic
from kaoffline.data.card import write_card
from kaoffline.data.layout import (
    DATA_PATH,
    DEFAULT_FEATURES,
    EPISODES_PATH,
    INFO,
    PROVENANCE,
    STATS,
    TASKS,
    arrow_schema,
    empty_info,
    tasks_table,
)
from kaoffline.data.provenance import with_carried
from kaoffline.data.schema import FPS, TASK
from kaoffline.data.stats import aggregate, aggregate_rows, per_episode_stats, serialise, stats_from_episode_index
from kaoffline.data.video import reopen, stats_column, video_keys, write_batch

ROW_GROUP_FRAMES = 4096


def row_groups(lengths: list[int], frames: int = ROW_GROUP_FRAMES) -> list[int]:
    """Row-group sizes of whole episodes, each about `frames` frames: one group per episode (what
    LeRobot's own writer gives) makes writing and reading short episodes several times slower."""
    sizes, current = [], 0
    for n in lengths:
        current += n
        if current >= frames:
            sizes.append(current)
            current = 0
    return sizes + [current] if current else sizes


class LeRobotWriter:
    """Appends batches of episodes to a LeRobot v3.0 dataset at `root`."""

    def __init__(self, root: Path, features: dict[str, dict], repo_id: str, meta: dict, robot_type: str | None = None):
        self.root = Path(root)
        self.repo_id = repo_id
        # info.json's features carry the provenance LeRobot's dataset tools keep (kaoffline.data.provenance)
        self.features = {**with_carried(features, meta), **DEFAULT_FEATURES}
        self.user_features = features
        self.videos = video_keys(features)  # video features: files of their own, no data column (kaoffline.data.video)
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
        info = json.loads((root / INFO).read_text())
        w = cls(root, features, repo_id, meta, info.get("robot_type"))
        w.total_episodes, w.total_frames = info["total_episodes"], info["total_frames"]
        kept, per_episode = set(), []
        for f in sorted((root / "meta/episodes").glob("*/*.parquet")):
            t = read_parquet(f)
            if to_numpy(t["episode_index"]).max() >= w.total_episodes:
                f.unlink()  # an append killed before info.json committed it
                continue
            kept.update(t["data/file_index"].to_pylist())
            per_episode.append(t)
        for f in sorted((root / "data").glob("*/*.parquet")):
            if int(f.stem.split("-")[1]) not in kept:
                f.unlink()
        w.next_file = max(kept) + 1 if kept else 0
        reopen(w.features, info, root, kept)
        w.stats = stats_from_episode_index(pa.concat_tables(per_episode), w.features) if per_episode else None
        return w

    # -- writing ------------------------------------------------------------------------------
    def append(self, episodes: list[dict[str, np.ndarray]]) -> None:
        """Write `episodes` (each a dict of (T, ...) arrays of `features`) as one data file."""
        if not episodes:
            return
        lengths = [len(next(iter(ep.values()))) for ep in episodes]
        n = sum(lengths)
        cols = {k: np.concatenate([ep[k] for ep in episodes]) for k in self.user_features if k not in self.videos}
        ep_index = np.repeat(np.arange(self.total_episodes, self.total_episodes + len(episodes)), lengths)
        frame_index = np.concatenate([np.arange(t) for t in lengths])
        cols["timestamp"] = (frame_index / FPS).astype(np.float32)
        cols["frame_index"] = frame_index.astype(np.int64)
        cols["episode_index"] = ep_index.astype(np.int64)
        cols["index"] = np.arange(self.total_frames, self.total_frames + n, dtype=np.int64)
        cols["task_index"] = np.zeros(n, dtype=np.int64)
        data = pa.Table.from_arrays(
            [feature_column(cols[k], self.features[k]) for k in self.schema.names], schema=self.schema
        )

        file_index = self.next_file
        first_write = not (self.root / INFO).exists()
        target = self.root
        if first_write:  # build the whole first version elsewhere, then one rename
            target = self.root.with_name(f".{self.root.name}.creating")
            shutil.rmtree(target, ignore_errors=True)
        write_parquet_atomic(data, target / DATA_PATH.format(chunk_index=0, file_index=file_index), row_groups(lengths))
        videos = write_batch(self.features, target, episodes, file_index) if self.videos else ({}, {})
        batch_stats = self._episode_index(episodes, lengths, cols, file_index, target, videos)
        self.stats = batch_stats if self.stats is None else aggregate([self.stats, batch_stats])
        self.total_episodes += len(episodes)
        self.total_frames += n
        self.next_file += 1
        if first_write:
            write_parquet_atomic(tasks_table([TASK]), target / TASKS)
            write_json_atomic(target / PROVENANCE, self.meta)
        write_json_atomic(target / INFO, self._info())  # the commit point of this append
        write_json_atomic(target / STATS, serialise(self.stats))
        write_card(target, self.repo_id, strict=False)  # the card follows every write; of the meta given
        if first_write:
            if self.root.exists():
                self.root.rmdir()  # an empty folder the user made; anything else was refused earlier
            os.replace(target, self.root)

    def _episode_index(self, episodes, lengths, cols, file_index, target, videos) -> dict:
        e = len(episodes)
        starts = self.total_frames + np.concatenate([[0], np.cumsum(lengths)[:-1]])
        columns = {
            "episode_index": to_arrow(np.arange(self.total_episodes, self.total_episodes + e, dtype=np.int64)),
            "tasks": pa.ListArray.from_arrays(to_arrow(np.arange(e + 1, dtype=np.int32)), strings([TASK] * e)),
            "length": to_arrow(np.array(lengths, dtype=np.int64)),
            "data/chunk_index": to_arrow(np.zeros(e, dtype=np.int64)),
            "data/file_index": to_arrow(np.full(e, file_index, dtype=np.int64)),
            "dataset_from_index": to_arrow(starts.astype(np.int64)),
            "dataset_to_index": to_arrow((starts + np.asarray(lengths)).astype(np.int64)),
            **videos[0],
        }
        batch_stats = {}
        for key in self.features:
            per_ep = videos[1][key] if key in videos[1] else per_episode_stats(cols[key], lengths)
            for stat, values in per_ep.items():
                columns[f"stats/{key}/{stat}"] = stats_column(values) if key in videos[1] else list_column(values)
            batch_stats[key] = aggregate_rows(per_ep)
        columns["meta/episodes/chunk_index"] = to_arrow(np.zeros(e, dtype=np.int64))
        columns["meta/episodes/file_index"] = to_arrow(np.full(e, file_index, dtype=np.int64))
        write_parquet_atomic(table(columns), target / EPISODES_PATH.format(chunk_index=0, file_index=file_index))
        return batch_stats

    def _info(self) -> dict:
        info = empty_info(self.features, self.robot_type)
        info.update(
            total_episodes=self.total_episodes,
            total_frames=self.total_frames,
            total_tasks=1,
            splits={"train": f"0:{self.total_episodes}"},
        )
        return info
