"""Where collected episodes go: one small interface over the LeRobot and MCAP backends."""

from __future__ import annotations

import importlib.metadata as md
import json
import os
from pathlib import Path

import numpy as np

from kaoffline.data.layout import PROVENANCE
from kaoffline.data.mcap_io import mcap_summary, write_mcap
from kaoffline.data.reader import read_info, read_provenance
from kaoffline.data.schema import SIM_STATE_KEY, collect_features, sim_state_feature
from kaoffline.data.video import camera_feature
from kaoffline.data.writer import LeRobotWriter
from kaoffline.errors import KaError

SCHEMA_VERSION = "kaoffline.collect/1"
# provenance fields that must match for a run to continue an existing output
RESUME_KEYS = ("schema", "env_id", "zone", "behaviour_policy", "seed", "observation_dim", "camera")


class OutputError(KaError, ValueError):
    """An output folder that cannot be written or continued."""


def package_versions() -> dict[str, str]:
    out = {}
    for name in ("kaoffline", "lerobot", "gymnasium", "gymnasium-robotics", "mujoco", "mcap", "numpy", "torch"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            pass
    return out


def provenance_for(cfg, env, policy) -> dict:
    from kaoffline.envs.zones import REACH_X_BY_Y, REACH_Y

    meta = {
        "schema": SCHEMA_VERSION,
        "kind": "collected",
        "env_id": cfg.env_id,
        "env_version": cfg.env_id.rsplit("-", 1)[-1],
        "zone": cfg.zone,
        "reach_threshold": {
            "y": REACH_Y.tolist(),
            "x": REACH_X_BY_Y.tolist(),
            "rule": "near: goal x <= reach_x(goal y), linear in y",
        },
        "distance_threshold": env.distance_threshold,
        "behaviour_policy": {
            "spec": cfg.policy,
            "name": policy.name,
            "noise_std": cfg.noise_std,
            "random_eps": cfg.random_eps,
        },
        "seed": cfg.seed,
        "observation_dim": env.obs_dim,
        "episode_length": 50,
        "contact": "gripper (link + fingers) / object contact in any of the 20 substeps",
        "sim_state": sim_state_provenance(env),
        "packages": package_versions(),
    }
    if cfg.camera:  # only then: a collection without a camera is the same bytes as before cameras
        meta["camera"] = camera_provenance(cfg.env_id, cfg.camera, cfg.camera_size)
    return meta


def camera_provenance(env_id: str, name: str, size: int) -> dict:
    """What `--camera` recorded: the feature, the view (kaoffline.render.scene.CAMERAS), the encoder."""
    from kaoffline.data.video import camera_key, encoder
    from kaoffline.render.scene import CAMERAS

    view = CAMERAS.get(env_id, CAMERAS["default"])
    return {
        "feature": camera_key(name),
        "name": name,
        "size": size,
        "view": {**view, "lookat": list(view["lookat"])},
        "frame": "frame t shows state s_t, before action a_t (MuJoCo offscreen rendering, MUJOCO_GL)",
        "encoder": "LeRobot's StreamingVideoEncoder, rgb_encoder_defaults(): "
        + ", ".join(f"{k}={v}" for k, v in encoder().get_codec_options().items())
        + f", vcodec={encoder().vcodec}, pix_fmt={encoder().pix_fmt}",
    }


def sim_state_provenance(env) -> dict:
    """What SIM_STATE_KEY holds: the mj_getState bits and the name of each value."""
    return {
        "feature": SIM_STATE_KEY,
        "mjtState": env.sim_state_spec,
        "names": env.sim_state_names(),
        "what": "MuJoCo's state at reset (mj_getState of the mjtState bits), then the goal (float64); "
        "kaoffline.envs.replay restores it and replays the actions",
    }


def dataset_features(meta: dict, obs_dim: int) -> dict:
    """The features a recording of this provenance holds: the contract's, and the simulator state
    at reset when the provenance describes one."""
    features = collect_features(obs_dim)
    if "sim_state" in meta:
        features.update(sim_state_feature(meta["sim_state"]["names"]))
    if "camera" in meta:
        features.update(camera_feature(meta["camera"]["name"], meta["camera"]["size"]))
    return features


def rollout_provenance(env_id: str, zone: str, seed: int, env, policy: dict) -> dict:
    """Provenance of rollouts recorded by training or evaluation (`--record`): the collection
    contract's fields, with `policy` as the behaviour policy."""
    return {
        "schema": SCHEMA_VERSION,
        "kind": "collected",
        "env_id": env_id,
        "zone": zone,
        "env_version": env_id.rsplit("-", 1)[-1],
        "distance_threshold": env.distance_threshold,
        "behaviour_policy": policy,
        "seed": seed,
        "observation_dim": env.obs_dim,
        "episode_length": 50,
        "contact": "gripper (link + fingers) / object contact in any of the 20 substeps",
        "sim_state": sim_state_provenance(env),
        "packages": package_versions(),
    }


def open_recording(path: str | Path, meta: dict, obs_dim: int) -> "LeRobotSink":
    path = Path(path)
    return LeRobotSink(path, meta, dataset_features(meta, obs_dim), repo_id=f"kaoffline/{path.name}")


def _check_resumable(path: Path, existing: dict, meta: dict) -> None:
    for key in RESUME_KEYS:
        if existing.get(key) != meta.get(key):
            raise OutputError(
                f"{path}: holds a dataset with {key}={json.dumps(existing.get(key))}, "
                f"this run has {key}={json.dumps(meta.get(key))}; refusing to mix them (choose another --out)"
            )


def _check_writable(folder: Path) -> None:
    probe = folder if folder.exists() else folder.parent
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise OutputError(f"{folder}: cannot create a folder here ({probe} is a file)")
    if not os.access(probe, os.W_OK):
        raise OutputError(f"{folder}: cannot write here ({probe} is not writable)")


class Sink:
    path: Path
    n_episodes: int

    def append(self, episodes: list[dict[str, np.ndarray]]) -> None: ...

    def close(self) -> None: ...


class LeRobotSink(Sink):
    def __init__(self, path: Path, meta: dict, features: dict, repo_id: str):
        self.path = path
        _check_writable(path)
        if path.exists() and any(path.iterdir()):
            if not (path / PROVENANCE).exists():
                raise OutputError(
                    f"{path}: exists and is not a kaoffline dataset (no {PROVENANCE}); refusing to overwrite"
                )
            _check_resumable(path, read_provenance(path), meta)
            info = read_info(path)
            if {k: list(v["shape"]) for k, v in features.items()} != {
                k: list(info["features"].get(k, {}).get("shape", [])) for k in features
            }:
                raise OutputError(
                    f"{path / 'meta/info.json'}: features differ from the collection schema; refusing to mix"
                )
            self.writer = LeRobotWriter.open_for_append(path, features, repo_id, meta)
        else:
            self.writer = LeRobotWriter(path, features, repo_id, meta)

    @property
    def n_episodes(self) -> int:
        return self.writer.total_episodes

    def append(self, episodes):
        self.writer.append(episodes)


class McapSink(Sink):
    """A folder of MCAP files, one per batch: episodes-<first index>.mcap."""

    def __init__(self, path: Path, meta: dict, features: dict):
        self.path, self.meta, self.features = path, meta, features
        _check_writable(path)
        self.n_episodes = 0
        if path.exists() and any(path.iterdir()):
            if not list(path.glob("episodes-*.mcap")):
                raise OutputError(f"{path}: exists and holds no kaoffline MCAP recording; refusing to overwrite")
            for tmp in path.glob(".*.tmp"):
                tmp.unlink()
            existing, self.n_episodes = mcap_summary(path)
            _check_resumable(path, existing, meta)

    def append(self, episodes):
        if episodes:
            write_mcap(
                self.path / f"episodes-{self.n_episodes:06d}.mcap", episodes, self.n_episodes, self.features, self.meta
            )
            self.n_episodes += len(episodes)


def open_sinks(out: Path, fmt: str, meta: dict, obs_dim: int, repo_id: str) -> list[Sink]:
    features = dataset_features(meta, obs_dim)
    # MCAP recordings are for viewing and carry the transitions only: the state at reset would add
    # 76 JSON numbers to every message (a LeRobot dataset converted to MCAP keeps it, as float64);
    # nor camera video (the LeRobot dataset beside holds it)
    mcap_features = {k: v for k, v in features.items() if k != SIM_STATE_KEY and v["dtype"] != "video"}
    sinks: list[Sink] = []
    if fmt in ("lerobot", "both"):
        sinks.append(LeRobotSink(out, meta, features, repo_id))
    if fmt == "mcap":
        sinks.append(McapSink(out, meta, mcap_features))
    if fmt == "both":
        sinks.append(McapSink(out / "mcap", meta, mcap_features))
    counts = {s.n_episodes for s in sinks}
    if len(counts) > 1:
        raise OutputError(
            f"{out}: the LeRobot dataset and the MCAP recording hold different episode counts {sorted(counts)}"
        )
    return sinks


__all__ = [
    "LeRobotSink",
    "McapSink",
    "OutputError",
    "Sink",
    "dataset_features",
    "open_recording",
    "open_sinks",
    "provenance_for",
    "rollout_provenance",
    "sim_state_provenance",
]
