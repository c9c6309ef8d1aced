"""`ka convert SRC DST`: MCAP recording <-> LeRobot dataset, lossless both ways."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from kaoffline.data.episodes import frames_to_episodes, stack_episodes
from kaoffline.data.layout import DEFAULT_FEATURES
from kaoffline.data.mcap_io import read_mcap, write_mcap
from kaoffline.data.reader import read_frames, read_info, read_provenance
from kaoffline.data.schema import DataError
from kaoffline.data.writer import LeRobotWriter
from kaoffline.locks import writer_lock


def is_mcap(path: Path) -> bool:
    path = Path(path)
    return path.suffix == ".mcap" or (
        path.is_dir() and any(path.glob("*.mcap")) and not (path / "meta/info.json").exists()
    )


def _check_exists(src: Path) -> Path:
    src = Path(src)
    if not src.exists():
        raise DataError(f"{src}: no such file or folder")
    return src


def _lerobot_frames(src: Path) -> tuple[dict, dict, dict]:
    info = read_info(src)
    features = {k: {**v, "shape": tuple(v["shape"])} for k, v in info["features"].items() if k not in DEFAULT_FEATURES}
    return read_frames(src), read_provenance(src), features


def load_frames(src: Path) -> tuple[dict[str, np.ndarray], dict, dict]:
    """(frames (N, ...) with `episode_index`, provenance, features) of a LeRobot dataset or an
    MCAP recording."""
    src = _check_exists(src)
    if is_mcap(src):
        episodes, meta, features = read_mcap(src)
        return stack_episodes(episodes), meta, features
    return _lerobot_frames(src)


def load_episodes(src: Path) -> tuple[list[dict], dict, dict]:
    """(episodes, provenance, features) of a LeRobot dataset or an MCAP recording."""
    src = _check_exists(src)
    if is_mcap(src):
        return read_mcap(src)
    frames, meta, features = _lerobot_frames(src)
    return frames_to_episodes(frames, features), meta, features


def convert(src: Path, dst: Path, batch: int = 100) -> dict:
    """Convert between formats: DST ending in .mcap (or SRC a LeRobot folder) writes MCAP."""
    src, dst = Path(src), Path(dst)
    _check_new(dst)
    episodes, meta, features = load_episodes(src)
    # the inputs are checked: lock DST, and look again that no one wrote it meanwhile (kaoffline.locks)
    with writer_lock(dst, "DST"):
        _check_new(dst)
        return _write(src, dst, episodes, meta, features, batch)


def _check_new(dst: Path) -> None:
    if dst.exists() and (dst.is_file() or any(dst.iterdir())):
        raise DataError(f"{dst}: already exists; refusing to overwrite")


def _write(src: Path, dst: Path, episodes: list[dict], meta: dict, features: dict, batch: int) -> dict:
    if dst.suffix == ".mcap" and not is_mcap(src):
        write_mcap(dst, episodes, 0, features, meta)  # one file, itself written under a temporary name
        return {"from": "lerobot", "to": "mcap", "episodes": len(episodes), "out": str(dst)}
    # a folder: built beside and renamed onto DST, so a killed conversion leaves no half output
    tmp = dst.with_name(f".{dst.name}.converting")
    shutil.rmtree(tmp, ignore_errors=True)
    if is_mcap(src):
        writer = LeRobotWriter(tmp, features, repo_id=f"kaoffline/{dst.name}", meta=meta)
        for i in range(0, len(episodes), batch):
            writer.append(episodes[i : i + batch])
    else:
        for i in range(0, len(episodes), batch):
            write_mcap(tmp / f"episodes-{i:06d}.mcap", episodes[i : i + batch], i, features, meta)
    if dst.exists():
        dst.rmdir()  # empty (_check_new): the rename needs it gone
    tmp.rename(dst)
    kind = ("mcap", "lerobot") if is_mcap(src) else ("lerobot", "mcap")
    return {"from": kind[0], "to": kind[1], "episodes": len(episodes), "out": str(dst)}
