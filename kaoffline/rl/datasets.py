"""Datasets (collected or annotated, LeRobot or MCAP) -> replay rows, with the checks that make a
bad input a one-line error naming the file and the field."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from kaoffline.credit import strategy as credit_strategy
from kaoffline.data.convert import load_frames
from kaoffline.data.episodes import episodes_array
from kaoffline.data.schema import DataError
from kaoffline.rl.buffer import contract_to_rows

REPLAY_FIELDS = (
    "observation.state",
    "observation.achieved_goal",
    "observation.desired_goal",
    "action",
    "next.observation.state",
    "next.observation.achieved_goal",
    "next.reward",
    "episode_index",
)
ANNOTATION_REWARDS = ("annotation.orig.reward", "annotation.final.reward")


def strategy_keys(strategy: str) -> tuple[str, ...]:
    """The annotation settings a strategy's rewards depend on: its params in the credit registry
    (D for CA_1, O for CA_2, both for zone; min_nominations for all that detect a key action)."""
    return credit_strategy(strategy).params


def load_replay_dataset(
    path: str | Path, env_id: str, obs_dim: int, need_annotation: dict | None = None, horizon: int = 50
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], dict]:
    """(episodes in the contract (E, T, ...), replay rows, provenance) of one dataset.

    `need_annotation` = the run's credit settings (`strategy`, `distribution_length`,
    `offset_length`, `min_nominations`, `predictor_sha256` or None): the dataset must carry
    `annotation.<v>.reward` made with the same ones; its rows then hold them as `r_orig` / `r_final`.
    """
    path = Path(path)
    frames, meta, features = load_frames(path)
    where = str(path / "meta/info.json") if (path / "meta/info.json").exists() else str(path)
    if meta.get("env_id") and meta["env_id"] != env_id:
        raise DataError(
            f"{path / 'meta/kaoffline.json'}: env_id is {meta['env_id']!r}, but this run trains on {env_id!r}"
        )
    for key in REPLAY_FIELDS:
        if key not in frames:
            raise DataError(f"{where}: no field {key!r} (needed to fill the replay buffer)")
    if frames["observation.state"].shape[-1] != obs_dim:
        raise DataError(
            f"{where}: field 'observation.state' has size {frames['observation.state'].shape[-1]}, "
            f"{env_id} observations have {obs_dim}"
        )
    for key in ("observation.state", "observation.desired_goal", "action", "next.observation.achieved_goal"):
        if not np.isfinite(frames[key]).all():
            raise DataError(f"{where}: field {key!r} holds NaN or inf values")
    ep = episodes_array(frames, where)
    if ep["action"].shape[1] != horizon:
        raise DataError(
            f"{where}: episodes are {ep['action'].shape[1]} steps long, the replay buffer holds {horizon}-step episodes"
        )
    rows = contract_to_rows(ep)
    if need_annotation:
        check_annotation(path, frames, meta, need_annotation)
        rows["r_orig"] = ep["annotation.orig.reward"][..., 0]
        rows["r_final"] = ep["annotation.final.reward"][..., 0]
    return ep, rows, meta


def check_annotation(path: Path, frames: dict, meta: dict, run: dict) -> None:
    """The dataset's reassigned rewards are the ones this run would compute: same strategy, the
    settings that strategy uses, and the same predictor (by the sha256 of its weights)."""
    strategy = run["strategy"]
    for key in ANNOTATION_REWARDS:
        if key not in frames:
            raise DataError(
                f"{path}: no field {key!r}; credit assignment with --her final reads it from an annotated "
                f"dataset: make one with `ka annotate --dataset {path} --predictor PREDICTOR "
                f"--strategy {strategy} --out {path}-{strategy}`"
            )
    made = meta.get("annotation", {})
    where = path / "meta/kaoffline.json"
    if made.get("strategy") != strategy:
        raise DataError(
            f"{where}: annotation.strategy is {json.dumps(made.get('strategy'))}, but --ca is {json.dumps(strategy)}"
        )
    for key in strategy_keys(strategy):
        if made.get(key) != run[key]:
            flag = "--" + key.replace("_", "-")
            raise DataError(
                f"{where}: annotation.{key} is {json.dumps(made.get(key))}, but this run has {flag} "
                f"{json.dumps(run[key])}; annotate again with the run's settings or give the run the dataset's"
            )
    sha = run.get("predictor_sha256")
    if sha and made.get("predictor", {}).get("sha256") != sha:
        raise DataError(
            f"{where}: annotation.predictor.sha256 is {json.dumps(made.get('predictor', {}).get('sha256'))}, "
            f"but --predictor has {json.dumps(sha)}: the dataset was annotated by another predictor"
        )
