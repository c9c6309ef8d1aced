"""Minari 0.5 datasets, written and read with Minari's own storage: `ka convert DATASET OUT --to minari`
and `ka convert MINARI OUT` back to a LeRobot dataset.

OUT is a Minari dataset folder (`OUT/data/metadata.json`, one folder per episode), what
`minari.load_dataset(ID)` finds at `$MINARI_DATASETS_PATH/ID` (`~/.minari/datasets/ID` by default)
and `minari.MinariDataset("OUT/data")` reads anywhere. An episode of T transitions is:

- `observations`: a dict of T + 1 rows, `observation` (observation.state, then the last
  next.observation.state), `achieved_goal` (likewise) and `desired_goal` (the goal, its last row repeated);
- `actions` (T, 4), `rewards` (T,) the sparse -1 / 0 rewards, `terminations` all False,
  `truncations` True at the time limit (next.done);
- `infos`: the other columns, T + 1 rows like every Minari info (row 0 is the reset's, before any
  transition: zero), row t + 1 the column at frame t: `is_success` (next.success), `contact`,
  `initial_sim_state` and, of an annotated dataset, `annotation.<variant>.predicted_reward`,
  `.key_action`, `.credited`, `.reward` (the reassigned reward), `.decisive` under their column names.
  Their shapes are the columns' ((T + 1, 1) for a scalar; Minari's arrow storage cannot read a 1-D info).

metadata.json holds, beside Minari's fields and the env spec of the gymnasium-robotics id (so
`recover_environment()` and d3rlpy's `get_minari` make the env), a `kaoffline` object: the provenance
(meta/kaoffline.json), the features and which info holds which column. From it the way back gives the
same columns value for value; a Minari dataset without it (any goal env's: a Dict observation of
observation, achieved_goal and desired_goal) gets the contract's columns, next.success from the
`is_success` or `success` info (else reward == 0, the sparse reward's success) and contact where an
info `contact` holds it.

Reading executes nothing: metadata.json is JSON, and the spaces are JSON in it (Minari's
`serialize_space`; no pickle anywhere in Minari 0.5). Minari builds the env (`gym.make(env_spec)`,
which imports the entry point's code) only to learn spaces that metadata.json lacks: such a
dataset is refused before Minari opens it. The arrow files hold plain Arrow types (pyarrow no longer
unpickles extension types); hdf5 is read by h5py, which unpickles nothing.
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np

from kaoffline.data.reader import DTYPES, PROVENANCE_FIELDS
from kaoffline.data.schema import SIM_STATE_KEY, DataError
from kaoffline.data.validate import check_values, field, one_line, read_json

STORAGES = ("arrow", "parquet", "hdf5")  # Minari 0.5's; arrow needs pyarrow only, hdf5 needs h5py
METADATA = "data/metadata.json"
BLOCK = "kaoffline"  # our object in metadata.json
BLOCK_SCHEMA = "kaoffline.minari/1"
# Minari's observation key -> (the column of frame t, the column of frame t + 1 or None: the last row repeated)
OBSERVATION = {
    "observation": ("observation.state", "next.observation.state"),
    "achieved_goal": ("observation.achieved_goal", "next.observation.achieved_goal"),
    "desired_goal": ("observation.desired_goal", None),
}
OBS_COLUMNS = {c for pair in OBSERVATION.values() for c in pair if c}
STEP_COLUMNS = ("action", "next.reward", "next.done")  # actions, rewards, truncations
# columns whose info has a name of the env's own info (Fetch's is_success, kaoffline's contact)
INFO_NAMES = {"next.success": "is_success", "complementary_info.contact": "contact", SIM_STATE_KEY: "initial_sim_state"}
NAMES = {3: ["x", "y", "z"]}  # of a goal feature
ACTION_NAMES = ["dx", "dy", "dz", "gripper"]
# Minari's dataset ids, `(namespace/)name-vN` (minari.dataset.minari_dataset.DATASET_ID_RE, version required)
DATASET_ID = re.compile(r"^(?:[-_\w][-_\w/]*[-_\w]+/)?[-_\w]+?-v\d+$")


def is_minari(path: Path) -> bool:
    """A Minari dataset folder (holding data/metadata.json), or its data folder (metadata.json)."""
    path = Path(path)
    return path.is_dir() and ((path / METADATA).is_file() or (path / "metadata.json").is_file())


def default_dataset_id(dst: Path) -> str:
    """`kaoffline/<DST's name>`, with `-v0` unless the name ends in a version."""
    name = Path(dst).name
    return f"kaoffline/{name if re.search(r'-v\d+$', name) else f'{name}-v0'}"


def _storage_class(storage: str, flag: str = "--storage"):
    """Minari's storage class of `storage`, or one line naming what it needs."""
    from minari.dataset._storages import get_minari_storage

    if storage not in STORAGES:
        raise DataError(f"{flag} {storage}: expected one of {', '.join(STORAGES)}")
    try:
        return get_minari_storage(storage)
    except ImportError:
        raise DataError(
            f"{flag} {storage}: Minari's {storage} storage needs h5py (`uv sync --group peer`, or `pip install 'minari[hdf5]'`)"
        ) from None


# -- writing ---------------------------------------------------------------------------------------
def _spaces(features: dict, where: Path):
    from gymnasium import spaces

    for key in (*OBS_COLUMNS, *STEP_COLUMNS):
        if key not in features:
            raise DataError(
                f"{where}: no feature {key!r} (a Minari goal-env dataset needs observation.state, its goals, "
                f"next.observation.*, action, next.reward and next.done)"
            )
    obs = spaces.Dict(
        {
            k: spaces.Box(-np.inf, np.inf, tuple(features[c]["shape"]), np.dtype(features[c]["dtype"]))
            for k, (c, _) in OBSERVATION.items()
        }
    )
    action = spaces.Box(-1.0, 1.0, tuple(features["action"]["shape"]), np.dtype(features["action"]["dtype"]))
    return obs, action


def _env_spec(env_id: str | None):
    """The gymnasium-robotics env spec of `env_id` (for `recover_environment`), or None."""
    if not isinstance(env_id, str):
        return None
    import gymnasium as gym

    from kaoffline.envs.fetch import register_fetch_envs

    register_fetch_envs()  # gymnasium-robotics's ids, its import notice kept quiet
    try:
        return gym.spec(env_id)
    except gym.error.Error:
        return None


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    """Bit for bit (-0.0 is not 0.0): the way back rebuilds one column from the other."""
    return a.shape == b.shape and np.ascontiguousarray(a).tobytes() == np.ascontiguousarray(b).tobytes()


def _buffer(ep: dict, e: int, info_of: dict, where: Path):
    from minari.data_collector.episode_buffer import EpisodeBuffer

    observations = {}
    for key, (now, after) in OBSERVATION.items():
        if after is not None:
            if not _same(ep[after][:-1], ep[now][1:]):
                t = next(t for t in range(len(ep[now]) - 1) if not _same(ep[after][t], ep[now][t + 1]))
                raise DataError(
                    f"{where}: episode {e}: {after} at frame {t} is not {now} at frame {t + 1} (a Minari episode "
                    f"holds one sequence of T + 1 observations)"
                )
            last = ep[after][-1:]
        else:
            last = ep[now][-1:]
        observations[key] = np.concatenate([ep[now], last])
    infos = {name: np.concatenate([np.zeros_like(ep[c][:1]), ep[c]]) for c, name in info_of.items()}
    return EpisodeBuffer(
        observations=observations,
        actions=ep["action"],
        rewards=ep["next.reward"].reshape(-1),
        terminations=np.zeros(len(ep["action"]), bool),
        truncations=ep["next.done"].reshape(-1).astype(bool),
        infos=infos or None,
    )


def write_minari(
    dst: Path,
    episodes: list[dict[str, np.ndarray]],
    meta: dict,
    features: dict,
    where: Path,
    dataset_id: str | None = None,
    storage: str = "arrow",
    batch: int = 100,
) -> str:
    """Write `episodes` as the Minari dataset folder `dst` (which must not exist: build it beside and
    rename); `where` names the source in errors. Returns the dataset id."""
    import minari
    from minari.dataset.minari_storage import MinariStorage

    dataset_id = dataset_id or default_dataset_id(dst)
    if not DATASET_ID.match(dataset_id):
        raise DataError(f"--dataset-id {dataset_id}: expected Minari's (namespace/)name-vN, e.g. kaoffline/push-v0")
    _storage_class(storage)
    obs_space, action_space = _spaces(features, where)
    info_of = {c: INFO_NAMES.get(c, c) for c in features if c not in OBS_COLUMNS and c not in STEP_COLUMNS}
    buffers = [_buffer(ep, e, info_of, where) for e, ep in enumerate(episodes)]  # every check before a write
    block = {
        "schema": BLOCK_SCHEMA,
        "provenance": meta,
        "features": {
            k: {"dtype": v["dtype"], "shape": list(v["shape"]), "names": v.get("names")} for k, v in features.items()
        },
        "infos": {name: c for c, name in info_of.items()},
    }
    dst = Path(dst).absolute()  # Minari's get_size joins its glob's paths onto the data path
    tmp = dst.with_name(f".{dst.name}.converting")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    store = MinariStorage.new(
        tmp / "data", obs_space, action_space, env_spec=_env_spec(meta.get("env_id")), data_format=storage
    )
    # Minari measures the whole folder again after each episode (quadratic in episodes: 12 of 15 s
    # for 200 episodes): measured once, at the end, instead
    store.get_size = lambda: 0.0
    for i in range(0, len(buffers), batch):
        store.update_episodes(buffers[i : i + batch])
    del store.get_size
    store.update_metadata({"dataset_id": dataset_id, "minari_version": minari.__version__, BLOCK: block})
    store.update_metadata({"dataset_size": store.get_size()})
    if dst.exists():
        dst.rmdir()  # empty (convert refused anything else): the rename needs it gone
    tmp.rename(dst)
    return dataset_id


# -- reading ---------------------------------------------------------------------------------------
def _box(space, name: str, where: Path):
    from gymnasium import spaces

    if not isinstance(space, spaces.Box) or len(space.shape) != 1:
        raise DataError(f"{where}: {name} is {space}, expected a Box of one dimension")
    return space


def _open(src: Path):
    """(metadata.json, MinariDataset) of a Minari dataset, its spaces checked before Minari reads it."""
    from gymnasium import spaces
    from minari.serialization import deserialize_space

    data = src / "data" if (src / METADATA).is_file() else src
    path = data / "metadata.json"
    metadata = read_json(path, dict, required={"data_format": str, "minari_version": str, "total_episodes": int})
    for key in ("observation_space", "action_space"):
        # without it Minari would gym.make the env spec to learn the space: import the env's code
        field(metadata, key, str, path)
    try:
        obs = deserialize_space(metadata["observation_space"])
        action = deserialize_space(metadata["action_space"])
    except (ValueError, KeyError, TypeError, NotImplementedError, AssertionError) as e:
        raise DataError(f"{path}: a space Minari cannot read ({type(e).__name__}: {one_line(e)})") from None
    keys = tuple(OBSERVATION)
    if not isinstance(obs, spaces.Dict) or not set(keys) <= set(obs.spaces):
        raise DataError(
            f"{path}: observation_space is {one_line(obs, 80)}, expected a Dict of {', '.join(keys)} (a goal-env dataset)"
        )
    for k in keys:
        _box(obs[k], f"observation_space[{k!r}]", path)
    _box(action, "action_space", path)
    import minari

    if metadata["minari_version"] not in minari.supported_dataset_versions:
        raise DataError(
            f"{path}: field 'minari_version' is {metadata['minari_version']!r}, expected one Minari "
            f"{minari.__version__} reads ({', '.join(sorted(minari.supported_dataset_versions))})"
        )
    _storage_class(metadata["data_format"], flag=f"{path}: data_format")
    try:
        return metadata, minari.MinariDataset(data)
    except Exception as e:  # Minari's reader raises what its storage raises
        raise DataError(f"{data}: not a readable Minari dataset ({type(e).__name__}: {one_line(e)})") from None


def _block(metadata: dict, path: Path) -> tuple[dict, dict, dict] | None:
    """(provenance, features, info name -> column) of our object in metadata.json, checked; None without one."""
    if BLOCK not in metadata:
        return None
    block = field(metadata, BLOCK, dict, path)
    meta = field(block, "provenance", dict, path, name=f"{BLOCK}.provenance")
    for key, types in PROVENANCE_FIELDS.items():
        field(meta, key, types, path, optional=True, name=f"{BLOCK}.provenance.{key}")
    features = field(block, "features", dict, path, name=f"{BLOCK}.features")
    for name, spec in features.items():
        label = f"{BLOCK}.features.{name}"
        field({label: spec}, label, dict, path)
        dtype = field(spec, "dtype", str, path, name=f"{label}.dtype")
        shape = field(spec, "shape", list, path, name=f"{label}.shape")
        if dtype not in DTYPES or len(shape) != 1 or not all(isinstance(n, int) and n >= 1 for n in shape):
            raise DataError(f"{path}: field {label!r} is {dtype} {shape}, expected one of {', '.join(DTYPES)} [n]")
    infos = field(block, "infos", dict, path, name=f"{BLOCK}.infos")
    missing = [c for c in features if c not in OBS_COLUMNS and c not in STEP_COLUMNS and c not in infos.values()]
    if missing or not all(c in features for c in infos.values()):
        raise DataError(f"{path}: field '{BLOCK}.infos' does not name every other feature once ({missing[:1]})")
    return meta, {k: {**v, "shape": tuple(v["shape"])} for k, v in features.items()}, infos


def _foreign(metadata: dict, dataset, first) -> tuple[dict, dict, dict]:
    """Provenance, features and infos of a goal-env Minari dataset kaoffline did not write."""
    obs, action = dataset.observation_space, dataset.action_space
    f32 = "float32"
    features = {}
    for key, (now, after) in OBSERVATION.items():
        n = obs[key].shape[0]
        for c in (now, after) if after else (now,):
            features[c] = {"dtype": f32, "shape": (n,), "names": None if key == "observation" else NAMES.get(n)}
    features["action"] = {"dtype": f32, "shape": action.shape, "names": ACTION_NAMES if action.shape == (4,) else None}
    features["next.reward"] = {"dtype": f32, "shape": (1,), "names": None}
    features["next.success"] = {"dtype": "bool", "shape": (1,), "names": None}
    features["next.done"] = {"dtype": "bool", "shape": (1,), "names": None}
    infos = {}
    success = next((k for k in ("is_success", "success") if k in first.infos), None)
    if success:
        infos[success] = "next.success"
    if "contact" in first.infos:
        features["complementary_info.contact"] = {"dtype": "bool", "shape": (1,), "names": None}
        infos["contact"] = "complementary_info.contact"
    spec = dataset.env_spec
    meta = {"kind": "converted", "source": {"format": "minari", "dataset_id": metadata.get("dataset_id")}}
    if spec is not None:
        meta = {"env_id": spec.id, **meta}
    return meta, features, infos


def _column(values, c: str, spec: dict, e: int, where: Path) -> np.ndarray:
    values = np.asarray(values)
    t = len(values)
    want = (t, *spec["shape"])
    if values.size != int(np.prod(want)):
        raise DataError(f"{where}: episode {e}: {c} has shape {values.shape}, expected {want}")
    out = values.reshape(want)
    dtype = np.dtype(spec["dtype"])
    if out.dtype != dtype:
        cast = out.astype(dtype)
        if dtype.kind == "b" and not np.isin(out, (0, 1)).all():
            raise DataError(f"{where}: episode {e}: {c} holds values other than 0 and 1, expected a flag")
        out = cast
    return out


def _episodes(dataset, path: Path):
    """Minari's episodes, a failure of its reader one line."""
    it = dataset.iterate_episodes()
    for e in range(dataset.total_episodes):
        try:
            ep = next(it)
        except Exception as err:  # Minari's reader raises what its storage raises
            raise DataError(
                f"{path.parent}: episode {e}: Minari cannot read it ({type(err).__name__}: {one_line(err)})"
            ) from None
        yield ep


def read_minari(src: Path) -> tuple[list[dict[str, np.ndarray]], dict, dict]:
    """(episodes, provenance, features) of a Minari dataset with goal observations."""
    src = Path(src)
    metadata, dataset = _open(src)
    path = (src / METADATA) if (src / METADATA).is_file() else src / "metadata.json"
    if dataset.total_episodes == 0:
        raise DataError(f"{path}: total_episodes is 0, expected at least one episode")
    ours = _block(metadata, path)
    episodes = []
    for e, ep in enumerate(_episodes(dataset, path)):
        if e == 0:
            meta, features, infos = ours or _foreign(metadata, dataset, ep)
        t = len(ep.actions)
        rows = sorted({len(v) for v in ep.observations.values()})
        if t < 1 or rows != [t + 1]:
            raise DataError(f"{path}: episode {e}: {t} actions and {rows} observations, expected T >= 1 and T + 1")
        cols = {"action": ep.actions, "next.reward": ep.rewards, "next.done": ep.truncations | ep.terminations}
        for key, (now, after) in OBSERVATION.items():
            cols[now] = ep.observations[key][:-1]
            if after:
                cols[after] = ep.observations[key][1:]
        for name, c in infos.items():
            if name not in ep.infos or len(ep.infos[name]) != t + 1:
                raise DataError(f"{path}: episode {e}: no info {name!r} of T + 1 = {t + 1} rows (column {c!r})")
            cols[c] = ep.infos[name][1:]
        if "next.success" not in cols:
            cols["next.success"] = ep.rewards == 0  # the sparse reward: 0 exactly where the goal is reached
        episodes.append({c: _column(cols[c], c, spec, e, path) for c, spec in features.items()})
    frames = {c: np.concatenate([ep[c] for ep in episodes]) for c in features}
    check_values(frames, path)  # the contract's value rules (rewards -1 / 0, probabilities)
    return episodes, meta, features


# -- d3rlpy ----------------------------------------------------------------------------------------
def to_d3rlpy(src: Path, reward: str | None = None):
    """A d3rlpy `MDPDataset` of a Minari goal-env dataset (`uv sync --group peer` installs d3rlpy):
    observations `observation` + `desired_goal` concatenated (what d3rlpy's GoalConcatWrapper gives
    the env's), T per episode with its actions, rewards and truncations; `reward`: an info to take
    the rewards from instead (e.g. "annotation.orig.reward", the CA-reassigned rewards).

    d3rlpy's own `get_minari` (2.8.1) concatenates Minari's T + 1 observations of every episode
    against its T actions, which shifts every episode after the first by one more step per episode
    (tests/data/test_minari.py shows it); this drops each episode's last observation instead, as
    d3rlpy's episodes hold it (a timed-out episode's last transition is never sampled)."""
    from d3rlpy.dataset import MDPDataset

    src = Path(src)
    _, dataset = _open(src)
    obs, actions, rewards, terminals, timeouts = [], [], [], [], []
    for e, ep in enumerate(dataset.iterate_episodes()):
        obs.append(np.concatenate([ep.observations["observation"], ep.observations["desired_goal"]], axis=-1)[:-1])
        actions.append(ep.actions)
        if reward is None:
            rewards.append(ep.rewards)
        elif reward in ep.infos:
            rewards.append(np.asarray(ep.infos[reward][1:]).reshape(len(ep.actions)))
        else:
            raise DataError(
                f"{src}: episode {e}: no info {reward!r} to take the rewards from (it has {sorted(ep.infos)})"
            )
        terminals.append(ep.terminations)
        timeouts.append(ep.truncations & ~ep.terminations)
    cat = lambda parts, dtype: np.concatenate(parts).astype(dtype)
    return MDPDataset(
        observations=cat(obs, np.float32),
        actions=cat(actions, np.float32),
        rewards=cat(rewards, np.float32),
        terminals=cat(terminals, np.float32),
        timeouts=cat(timeouts, np.float32),
    )
