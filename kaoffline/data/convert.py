"""`ka convert SRC DST`: LeRobot dataset <-> MCAP recording, LeRobot <-> Minari dataset, lossless both ways."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from kaoffline.data.episodes import frames_to_episodes, stack_episodes
from kaoffline.data.layout import DEFAULT_FEATURES
from kaoffline.data.mcap_io import read_mcap, write_mcap
from kaoffline.data.minari_io import is_minari, read_minari, write_minari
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


FORMATS = ("lerobot", "mcap", "minari")


def source_format(src: Path) -> str:
    """ "mcap", "minari" or "lerobot" (a folder with meta/), or one line saying SRC is none of them."""
    src = _check_exists(src)
    if is_mcap(src):
        return "mcap"
    if is_minari(src):
        return "minari"
    if src.is_dir() and (src / "meta").is_dir():
        return "lerobot"
    raise DataError(
        f"{src}: neither a LeRobot dataset (meta/info.json), an MCAP recording (.mcap) nor a Minari dataset "
        f"(data/metadata.json)"
    )


def target_format(src: Path, fmt: str, to: str | None) -> str:
    """`to`, checked, or the default: LeRobot from MCAP and Minari, MCAP from LeRobot."""
    if to is None:
        return "lerobot" if fmt in ("mcap", "minari") else "mcap"
    if to not in FORMATS:
        raise DataError(f"--to {to}: expected one of {', '.join(FORMATS)}")
    if to == fmt:
        raise DataError(f"--to {to}: {src} is already one; expected another format")
    return to


def convert(
    src: Path,
    dst: Path,
    batch: int = 100,
    to: str | None = None,
    dataset_id: str | None = None,
    storage: str | None = None,
) -> dict:
    """Convert between formats (`to`: see target_format); `dataset_id` and `storage` (default arrow)
    are the Minari dataset's (kaoffline.data.minari_io)."""
    src, dst = Path(src), Path(dst)
    fmt = source_format(src)
    to = target_format(src, fmt, to)
    if to != "minari" and (dataset_id is not None or storage is not None):
        raise DataError(f"{'--dataset-id' if dataset_id is not None else '--storage'}: only for --to minari")
    _check_new(dst)
    episodes, meta, features = _load(src, fmt)
    # the inputs are checked: lock DST, and look again that no one wrote it meanwhile (kaoffline.locks)
    with writer_lock(dst, "DST"):
        _check_new(dst)
        out = {"from": fmt, "to": to, "episodes": len(episodes), "out": str(dst)}
        if to == "minari":
            out["dataset_id"] = write_minari(dst, episodes, meta, features, src, dataset_id, storage or "arrow", batch)
        else:
            _write(dst, to, episodes, meta, features, batch)
        return out


def _load(src: Path, fmt: str) -> tuple[list[dict], dict, dict]:
    if fmt == "minari":
        return read_minari(src)
    return load_episodes(src)


def _check_new(dst: Path) -> None:
    if dst.exists() and (dst.is_file() or any(dst.iterdir())):
        raise DataError(f"{dst}: already exists; refusing to overwrite")


def _write(dst: Path, to: str, episodes: list[dict], meta: dict, features: dict, batch: int) -> None:
    if to == "mcap" and dst.suffix == ".mcap":
        write_mcap(dst, episodes, 0, features, meta)  # one file, itself written under a temporary name
        return
    # a folder: built beside and renamed onto DST, so a killed conversion leaves no half output
    tmp = dst.with_name(f".{dst.name}.converting")
    shutil.rmtree(tmp, ignore_errors=True)
    if to == "lerobot":
        writer = LeRobotWriter(tmp, features, repo_id=f"kaoffline/{dst.name}", meta=meta)
        for i in range(0, len(episodes), batch):
            writer.append(episodes[i : i + batch])
    else:
        for i in range(0, len(episodes), batch):
            write_mcap(tmp / f"episodes-{i:06d}.mcap", episodes[i : i + batch], i, features, meta)
    if dst.exists():
        dst.rmdir()  # empty (_check_new): the rename needs it gone
    tmp.rename(dst)
