"""Camera video in a dataset, the LeRobot way (`ka collect --camera front`, kept by `ka annotate`).

A camera is the feature `observation.images.<name>` of dtype "video": no column in the data
files; its frames are MP4 files under `videos/<key>/chunk-000/file-NNN.mp4`, each the episodes of
one written batch one after another, and each episode's span in `meta/episodes` as
`videos/<key>/{chunk_index,file_index,from_timestamp,to_timestamp}` with its stats
`stats/<key>/*` (per channel, shape (3, 1, 1), in [0, 1]). info.json's feature carries the video
info LeRobot reads back (`info`), and `video_path` is set. All of it is LeRobot 0.6's own code:

- encoding: `StreamingVideoEncoder` (what `LeRobotDataset.create(streaming_encoding=True)` feeds
  frames to) with LeRobot's default RGB encoder (`rgb_encoder_defaults()`: AV1 through
  libsvtav1, crf 30, a keyframe every 2 frames, yuv420p);
- one file of several episodes: `concatenate_video_files` (packets copied, no re-encoding), the
  spans from `get_video_duration_in_s`, as `DatasetWriter._save_episode_video` does;
- the feature's `info`: `get_video_info(file, encoder)`, as `update_video_info` does;
- the stats: the streaming encoder's (RunningQuantileStats of the frames), divided by 255, as
  `DatasetWriter.save_episode` stores them with streaming encoding (LeRobot's exact
  `compute_episode_stats` of 256 px frames took 1.8 s an episode here, four times the rendering).

Frame t of an episode is the picture of state s_t, the state action a_t is taken in (the
`observation.state` of frame t). Rendering happens in the collection workers
(`kaoffline.render.scene`: the camera of `ka render`); encoding too, so only the MP4 bytes travel.
The same seed gives the same bytes: SVT-AV1's output does not depend on its thread count, and the
MP4 muxer writes no dates.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa

from kaoffline.data.arrow import read_parquet, to_arrow, to_numpy
from kaoffline.data.layout import VIDEO_PATH

CAMERAS = ("front",)  # `--camera`: the view `ka render` uses (kaoffline.render.scene.CAMERAS)
DEFAULT_SIZE = 256
VIDEO_COLUMNS = ("chunk_index", "file_index", "from_timestamp", "to_timestamp")
# LeRobot's encoder libraries print their banner to stderr unless told otherwise (SVT-AV1: errors only)
os.environ.setdefault("SVT_LOG", "1")


def camera_key(name: str) -> str:
    return f"observation.images.{name}"


def camera_feature(name: str, size: int) -> dict[str, dict]:
    """The feature spec of a `size` x `size` RGB camera, as `LeRobotDataset.create` takes it."""
    return {camera_key(name): {"dtype": "video", "shape": (size, size, 3), "names": ["height", "width", "channels"]}}


def video_keys(features: dict[str, dict]) -> list[str]:
    return [k for k, v in features.items() if v.get("dtype") == "video"]


def encoder():
    """LeRobot's default RGB encoder settings (what its own writer uses without a `rgb_encoder`)."""
    from lerobot.configs import rgb_encoder_defaults

    return rgb_encoder_defaults()


@dataclass
class Clip:
    """One episode's frames as video: a whole MP4 of its own (`data`, as collected) or the span
    [start, end) seconds of a dataset's file (`path`, as `ka annotate` keeps it); with the
    episode's stats (LeRobot's per-episode stats of a video feature)."""

    stats: dict[str, np.ndarray]
    data: bytes | None = None
    path: Path | None = None
    start: float = 0.0
    end: float = 0.0


def encode_episode(frames: np.ndarray, fps: int) -> Clip:
    """One episode's RGB frames (T, H, W, 3) uint8 as an MP4 (LeRobot's streaming encoder)."""
    from lerobot.datasets.video_utils import StreamingVideoEncoder

    key = "frames"
    # a queue that holds the whole episode: the encoder drops frames from a full one
    enc = StreamingVideoEncoder(fps, rgb_encoder=encoder(), queue_maxsize=len(frames) + 1, encoder_threads=1)
    with tempfile.TemporaryDirectory(prefix="kaoffline-video-") as tmp:
        enc.start_episode([key], Path(tmp))
        try:
            for f in frames:
                enc.feed_frame(key, f)
            path, stats = enc.finish_episode()[key]
        finally:
            enc.close()
        # LeRobot's `save_episode` with streaming encoding: per channel (C, 1, 1) in [0, 1], the count
        # in pixels; float64, as its episode index stores them (they go through Python floats)
        stats = {
            k: v.astype(np.int64)
            if k == "count"
            else np.squeeze(v.reshape(1, -1, 1, 1) / 255.0, axis=0).astype(np.float64)
            for k, v in stats.items()
        }
        return Clip(stats, data=path.read_bytes())


def write_clips(target: Path, key: str, clips: list[Clip], file_index: int) -> dict[str, np.ndarray]:
    """The clips of one batch of episodes as one file, `file_index`, under `target`; returns the
    episodes' `videos/<key>/...` columns. Clips of a dataset's file bring that file whole (its
    packets copied), so the frames are the source's bit for bit."""
    from lerobot.datasets.video_utils import concatenate_video_files, get_video_duration_in_s

    dest = target / VIDEO_PATH.format(video_key=key, chunk_index=0, file_index=file_index)
    dest.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=".video-", dir=target) as tmp:
        files: dict[object, Path] = {}  # each source file once, in order of first use
        for i, c in enumerate(clips):
            if c.data is not None:
                files[i] = Path(tmp) / f"episode-{i}.mp4"
                files[i].write_bytes(c.data)
            elif c.path not in files:
                files[c.path] = Path(c.path)
        offsets, durations, at = {}, {}, 0.0
        for source, path in files.items():
            offsets[source], durations[source] = at, get_video_duration_in_s(path)
            at += durations[source]
        whole = Path(tmp) / "file.mp4"
        if len(files) == 1:
            shutil.copyfile(next(iter(files.values())), whole)
        else:
            import av

            av.logging.set_level(av.logging.ERROR)  # the MP4 muxer's notes on its second pass
            concatenate_video_files(list(files.values()), whole)
        os.replace(whole, dest)
    spans = [
        (offsets[i], offsets[i] + durations[i])
        if c.data is not None
        else (offsets[c.path] + c.start, offsets[c.path] + c.end)
        for i, c in enumerate(clips)
    ]
    e = len(clips)
    return {
        "chunk_index": np.zeros(e, np.int64),
        "file_index": np.full(e, file_index, np.int64),
        "from_timestamp": np.array([s for s, _ in spans], np.float64),
        "to_timestamp": np.array([t for _, t in spans], np.float64),
    }


def stats_column(values: np.ndarray) -> pa.Array:
    """(E, C, 1, 1) per-episode stats as the nested list column LeRobot's episode index holds
    (list<list<list<double>>>); (E, 1) counts as list<int64>."""
    col = to_arrow(np.ascontiguousarray(values).reshape(-1))
    for size in reversed(values.shape[1:]):
        col = pa.ListArray.from_arrays(to_arrow(np.arange(0, len(col) + 1, size, dtype=np.int32)), col)
    return col


def video_info(path: Path) -> dict:
    """info.json's `info` of a video feature, from its first file (LeRobot's `update_video_info`)."""
    from lerobot.datasets.video_utils import get_video_info

    return get_video_info(path, encoder())


def source_clips(root: Path, key: str) -> list[Clip]:
    """The clips of every episode of the dataset at `root` (in episode order), from meta/episodes."""
    from kaoffline.data.stats import STAT_NAMES

    files = sorted((root / "meta/episodes").glob("*/*.parquet"))
    if not files:
        return []
    t = pa.concat_tables([read_parquet(f) for f in files])
    order = np.argsort(to_numpy(t["episode_index"]), kind="stable")
    cols = {c: to_numpy(t[f"videos/{key}/{c}"])[order] for c in VIDEO_COLUMNS}
    n = len(order)
    stats = {s: to_numpy(t[f"stats/{key}/{s}"]).reshape(n, -1)[order] for s in STAT_NAMES}
    return [
        Clip(
            {s: v[i].reshape(1) if s == "count" else v[i].reshape(-1, 1, 1) for s, v in stats.items()},
            path=root
            / VIDEO_PATH.format(
                video_key=key, chunk_index=int(cols["chunk_index"][i]), file_index=int(cols["file_index"][i])
            ),
            start=float(cols["from_timestamp"][i]),
            end=float(cols["to_timestamp"][i]),
        )
        for i in range(n)
    ]


def write_batch(
    features: dict[str, dict], target: Path, episodes: list[dict], file_index: int
) -> tuple[dict[str, pa.Array], dict[str, dict[str, np.ndarray]]]:
    """The writer's hook: each video feature's clips of `episodes` as file `file_index`; returns
    the episode index's `videos/...` columns (LeRobot's order) and each feature's per-episode
    stats (E, C, 1, 1) (counts (E, 1)). The first file of a feature gives its info.json `info`
    (set in `features`)."""
    columns, stats = {}, {}
    for key in video_keys(features):
        clips = [ep[key] for ep in episodes]
        spans = write_clips(target, key, clips, file_index)
        for c in VIDEO_COLUMNS:
            columns[f"videos/{key}/{c}"] = to_arrow(spans[c])
        stats[key] = {s: np.stack([c.stats[s] for c in clips]) for s in clips[0].stats}
        if "info" not in features[key]:
            first = target / VIDEO_PATH.format(video_key=key, chunk_index=0, file_index=file_index)
            features[key] = {**features[key], "info": video_info(first)}
    return columns, stats


def reopen(features: dict[str, dict], info: dict, root: Path, committed_files: set[int]) -> None:
    """Continuing a dataset: each video feature's `info` from its info.json, and the video files
    of an append that info.json never committed removed (a file's index is its data file's)."""
    for key in video_keys(features):
        if "info" in info["features"].get(key, {}):
            features[key] = {**features[key], "info": info["features"][key]["info"]}
        for f in (root / "videos" / key).glob("*/*.mp4"):
            if int(f.stem.split("-")[1]) not in committed_files:
                f.unlink()


def frame_features(features: dict[str, dict]) -> dict[str, dict]:
    """The features that are data columns (every one but the videos)."""
    return {k: v for k, v in features.items() if v.get("dtype") != "video"}


def check_video_feature(spec: dict, path: Path, key: str) -> None:
    """A video feature of info.json: shape [height, width, channels] (DataError otherwise)."""
    from kaoffline.data.schema import DataError

    shape = spec.get("shape")
    if not (
        isinstance(shape, list)
        and len(shape) == 3
        and all(isinstance(n, int) and not isinstance(n, bool) and n >= 1 for n in shape)
    ):
        raise DataError(f"{path}: field '{key}.shape' is {shape}, expected [height, width, channels] (a video feature)")
