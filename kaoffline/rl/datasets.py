"""Datasets (collected or annotated, LeRobot or MCAP) -> replay rows, with the checks that make a
bad input a one-line error naming the file and the field."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from kaoffline.data.convert import load_frames
from kaoffline.data.lerobot_io import episodes_array
from kaoffline.data.schema import DataError
from kaoffline.rl.replay import contract_to_rows

REPLAY_FIELDS = ("observation.state", "observation.achieved_goal", "observation.desired_goal", "action",
                 "next.observation.state", "next.observation.achieved_goal", "next.reward", "episode_index")
ANNOTATION_REWARDS = ("annotation.orig.reward", "annotation.final.reward")


def load_replay_dataset(path: str | Path, env_id: str, obs_dim: int, need_annotation: str | None = None,
                        horizon: int = 50) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], dict]:
    """(episodes in the contract (E, T, ...), replay rows, provenance) of one dataset.

    `need_annotation` = a strategy name: the dataset must carry `annotation.<v>.reward` made
    with that strategy; its rows then hold them as `r_orig` / `r_final`.
    """
    path = Path(path)
    frames, meta, features = load_frames(path)
    where = str(path / "meta/info.json") if (path / "meta/info.json").exists() else str(path)
    if meta.get("env_id") and meta["env_id"] != env_id:
        raise DataError(f"{path / 'meta/kaoffline.json'}: env_id is {meta['env_id']!r}, but this run trains on {env_id!r}")
    for key in REPLAY_FIELDS:
        if key not in frames:
            raise DataError(f"{where}: no field {key!r} (needed to fill the replay buffer)")
    if frames["observation.state"].shape[-1] != obs_dim:
        raise DataError(f"{where}: field 'observation.state' has size {frames['observation.state'].shape[-1]}, "
                        f"{env_id} observations have {obs_dim}")
    for key in ("observation.state", "observation.desired_goal", "action", "next.observation.achieved_goal"):
        if not np.isfinite(frames[key]).all():
            raise DataError(f"{where}: field {key!r} holds NaN or inf values")
    ep = episodes_array(frames, where)
    if ep["action"].shape[1] != horizon:
        raise DataError(f"{where}: episodes are {ep['action'].shape[1]} steps long, the replay buffer holds {horizon}-step episodes")
    rows = contract_to_rows(ep)
    if need_annotation:
        for key in ANNOTATION_REWARDS:
            if key not in frames:
                raise DataError(f"{where}: no field {key!r}; credit assignment with --her final reads it from an annotated "
                                f"dataset: make one with `ka annotate --dataset {path} --predictor PREDICTOR "
                                f"--strategy {need_annotation} --out {path}-{need_annotation}`")
        made_with = meta.get("annotation", {}).get("strategy")
        if made_with and made_with != need_annotation:
            raise DataError(f"{path / 'meta/kaoffline.json'}: annotation.strategy is {made_with!r}, but --ca is {need_annotation!r}")
        rows["r_orig"] = ep["annotation.orig.reward"][..., 0]
        rows["r_final"] = ep["annotation.final.reward"][..., 0]
    return ep, rows, meta
