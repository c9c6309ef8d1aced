"""A dataset's episodes as replay needs them: the simulator state at reset, actions, recorded outcomes.

    from kaoffline.data.replayable import load_replayable_episodes
    from kaoffline.envs.replay import replay_episode
    ep = load_replayable_episodes("datasets/slide")      # states at reset, actions, recorded outcomes
    obs = replay_episode(ep.env_id, ep.zone, ep.initial_states[0], ep.actions[0])

A dataset that cannot be replayed (no simulator state, a lossy copy of it, another MuJoCo's layout)
is refused in one line naming the `ka collect` command that records it again; `check_replay`
compares a replay (`kaoffline.envs.replay`) with what the dataset recorded.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kaoffline.data.schema import SIM_STATE_KEY, DataError
from kaoffline.envs.fetch import FetchEnv, make_env


class ReplayError(DataError):
    """A dataset that cannot be replayed (no simulator state, another layout) or whose replay
    does not reproduce it."""


@dataclass
class ReplayData:
    """The episodes of a dataset as replay needs them, (E, T, ...) arrays."""

    root: Path
    env_id: str
    zone: str
    initial_states: np.ndarray  # (E, D) float64
    actions: np.ndarray  # (E, T, 4) float32
    success: np.ndarray  # (E, T) recorded next.success
    observation: np.ndarray  # (E, T, obs_dim) recorded observation.state (float32)
    episode_index: np.ndarray  # (E,)


def collect_command(meta: dict, episodes: int | None = None) -> str:
    """The `ka collect` command that records these episodes again, simulator state included."""
    policy = meta.get("behaviour_policy") or {}
    parts = ["ka collect", f"--env {meta.get('env_id', 'ENV')}"]
    if meta.get("zone", "all") != "all":
        parts.append(f"--zone {meta['zone']}")
    spec = policy.get("spec", "POLICY") if isinstance(policy, dict) else "POLICY"
    parts.append(f"--policy {spec}")
    for key, flag in (("noise_std", "--noise-std"), ("random_eps", "--random-eps")):
        if isinstance(policy, dict) and policy.get(key):
            parts.append(f"{flag} {policy[key]}")
    parts += [f"--seed {meta.get('seed', 0)}", f"--episodes {episodes if episodes else 'N'}", "--out DIR"]
    return " ".join(parts)


def check_replayable(root: Path, features: dict, meta: dict, names: list[str], episodes: int | None = None) -> None:
    """Raise ReplayError unless the dataset's `features` (meta/info.json's) hold the simulator state
    at reset in `names`' layout; `episodes`: its episode count, for the `ka collect` command."""
    feature = features.get(SIM_STATE_KEY)
    if feature is None:
        raise ReplayError(
            f"{Path(root) / 'meta/info.json'}: no {SIM_STATE_KEY!r} feature (the simulator state "
            f"at reset that replay starts from; collected before kaoffline recorded it); "
            f"record it with `{collect_command(meta, episodes)}`"
        )
    if feature.get("dtype") != "float64" or list(feature.get("shape", [])) != [len(names)]:
        raise ReplayError(
            f"{Path(root) / 'meta/info.json'}: feature {SIM_STATE_KEY!r} is "
            f"{feature.get('dtype')}{tuple(feature.get('shape', []))}, expected float64({len(names)},) "
            f"for {meta.get('env_id')} (a conversion lost precision?); "
            f"record it with `{collect_command(meta, episodes)}`"
        )
    if feature.get("names") not in (None, names):
        recorded = (meta.get("packages") or {}).get("mujoco", "unknown")
        raise ReplayError(
            f"{Path(root) / 'meta/info.json'}: feature {SIM_STATE_KEY!r} has another value layout "
            f"than this MuJoCo's for {meta.get('env_id')} (recorded with mujoco {recorded}); "
            f"replay with that version, or record again with `{collect_command(meta, episodes)}`"
        )


def load_replayable_episodes(root: str | Path, env: FetchEnv | None = None) -> ReplayData:
    """A dataset's episodes for replay; ReplayError (one line) when it lacks the simulator state."""
    from kaoffline.data.episodes import episodes_array
    from kaoffline.data.reader import read_frames, read_info, read_provenance

    root = Path(root)
    info, meta = read_info(root), read_provenance(root)
    replayable_env(root, info.get("features", {}), meta, info.get("total_episodes"), env)
    frames = read_frames(root, columns=[SIM_STATE_KEY, "action", "next.success", "observation.state", "frame_index"])
    return replay_data(root, meta, episodes_array(frames, str(root)))


def _env_id(root: Path, meta: dict) -> str:
    env_id = meta.get("env_id")
    if not isinstance(env_id, str):
        raise ReplayError(f"{root / 'meta/kaoffline.json'}: no 'env_id' (expected the Fetch env that recorded it)")
    return env_id


def replay_env(root: str | Path, meta: dict) -> FetchEnv:
    """The env (and goal zone) that recorded a dataset, from its provenance."""
    return make_env(_env_id(Path(root), meta), zone=meta.get("zone", "all"))


def replayable_env(
    root: str | Path, features: dict, meta: dict, episodes: int | None = None, env: FetchEnv | None = None
) -> FetchEnv:
    """`replay_env` (or `env`), once `check_replayable` has accepted the dataset for it."""
    env = env if env is not None else replay_env(root, meta)
    check_replayable(Path(root), features, meta, env.sim_state_names(), episodes)
    return env


def replay_data(root: str | Path, meta: dict, ep: dict[str, np.ndarray]) -> ReplayData:
    """ReplayData from (E, T, ...) episode arrays already read (with SIM_STATE_KEY, action,
    next.success, observation.state, frame_index, episode_index) of a dataset that
    `check_replayable` accepted."""
    root = Path(root)
    states = ep[SIM_STATE_KEY]
    if not (states == states[:, :1]).all():
        raise ReplayError(
            f"{root}: {SIM_STATE_KEY!r} differs between frames of one episode (expected the state "
            "at reset on every frame)"
        )
    if not (ep["frame_index"] == np.arange(ep["frame_index"].shape[1])).all():
        raise ReplayError(f"{root}: episodes do not start at frame 0 (replay starts from the state at reset)")
    return ReplayData(
        root,
        _env_id(root, meta),
        meta.get("zone", "all"),
        states[:, 0],
        ep["action"],
        ep["next.success"][..., 0].astype(bool),
        ep["observation.state"],
        ep["episode_index"][:, 0],
    )


def check_replay(data: ReplayData, episode: int, replayed: dict[str, np.ndarray]) -> None:
    """Raise ReplayError unless `replayed` (replay_episode of episode row `episode`) reproduces the
    recorded observations and successes."""
    rec = data.observation[episode]
    got = replayed["observation"][:-1].astype(np.float32)
    bad = np.flatnonzero((got != rec).any(axis=1))
    if len(bad) or (replayed["success"] != data.success[episode]).any():
        t = int(bad[0]) if len(bad) else int(np.flatnonzero(replayed["success"] != data.success[episode])[0])
        raise ReplayError(
            f"{data.root}: episode {int(data.episode_index[episode])} replays differently from step {t} "
            "(another MuJoCo or gymnasium-robotics than recorded it? see meta/kaoffline.json 'packages')"
        )


__all__ = [
    "ReplayData",
    "ReplayError",
    "check_replay",
    "check_replayable",
    "collect_command",
    "load_replayable_episodes",
    "replay_data",
    "replay_env",
    "replayable_env",
]
