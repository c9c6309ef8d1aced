"""`ka convert --to minari`: a Minari 0.5 dataset that Minari's own reader and d3rlpy read, and back.

The source is an annotated FetchPush dataset made by the functions `ka collect`, `ka train
predictor` and `ka annotate` call. Every expected value is read from the source's parquet files
with pyarrow, not by kaoffline's reader; the Minari side is read by Minari (`minari.load_dataset`
with MINARI_DATASETS_PATH in tmp: ~/.minari is never touched) and by d3rlpy.
"""

import json
import shutil
import warnings

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from conftest import ka, load_lerobot, tree_bytes

from kaoffline.data import convert
from kaoffline.data.schema import DataError

EPISODES, T_LEN = 3, 50
DATASET_ID = "kaoffline/push-ca1-v0"
VARIANTS = ("orig", "final")


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """{"src": the annotated LeRobot dataset, "minari": MINARI_DATASETS_PATH, "out": our export in it}."""
    from kaoffline.annotate import AnnotateConfig, annotate_dataset
    from kaoffline.collect import CollectConfig, collect
    from kaoffline.predictor.run import train_predictor
    from kaoffline.predictor.train import TrainConfig

    root = tmp_path_factory.mktemp("minari")
    collect(
        CollectConfig(
            env_id="FetchPush-v4", out=str(root / "push"), episodes=EPISODES, policy="scripted", seed=1, noise_std=0.1
        ),
        progress=False,
    )
    train_predictor([str(root / "push")], str(root / "pred"), TrainConfig(horizon=T_LEN, epochs=1))
    annotate_dataset(str(root / "push"), str(root / "pred"), str(root / "push-ca1"), AnnotateConfig(strategy="ca1"))
    out = root / "datasets" / DATASET_ID
    r = convert(root / "push-ca1", out, to="minari")
    assert r == {"from": "lerobot", "to": "minari", "episodes": EPISODES, "out": str(out), "dataset_id": DATASET_ID}
    return {"src": root / "push-ca1", "minari": root / "datasets", "out": out, "root": root}


def _parquet(root) -> dict[str, np.ndarray]:
    """Every column of a LeRobot dataset's data files, read with pyarrow: (N, ...) numpy arrays."""
    table = pa.concat_tables([pq.read_table(p) for p in sorted((root / "data").glob("chunk-*/file-*.parquet"))])
    out = {}
    for name in table.column_names:
        col = table[name].combine_chunks()
        if pa.types.is_fixed_size_list(col.type):
            out[name] = col.flatten().to_numpy(zero_copy_only=False).reshape(len(col), col.type.list_size)
        else:
            out[name] = col.to_numpy(zero_copy_only=False).reshape(len(col), 1)
    return out


def _episode(cols: dict, e: int) -> dict:
    rows = cols["episode_index"][:, 0] == e
    return {k: v[rows] for k, v in cols.items()}


@pytest.fixture
def minari_path(made, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(made["minari"]))
    return made["minari"]


def test_minari_reads_ours_with_the_lerobot_values(made, minari_path):
    import minari

    dataset = minari.load_dataset(DATASET_ID)
    assert dataset.total_episodes == EPISODES and dataset.total_steps == EPISODES * T_LEN
    assert sorted(dataset.observation_space.spaces) == ["achieved_goal", "desired_goal", "observation"]
    assert dataset.env_spec.id == "FetchPush-v4" and dataset.env_spec.max_episode_steps == T_LEN
    cols = _parquet(made["src"])
    assert cols["annotation.orig.key_action"].any()  # the variants hold key actions to carry
    for e, ep in enumerate(dataset.iterate_episodes()):
        want = _episode(cols, e)
        assert ep.id == e and len(ep) == T_LEN
        np.testing.assert_array_equal(ep.actions, want["action"])
        np.testing.assert_array_equal(ep.rewards, want["next.reward"][:, 0])
        assert set(np.unique(ep.rewards)) <= {-1.0, 0.0}  # the original sparse rewards, not the reassigned ones
        np.testing.assert_array_equal(ep.truncations, want["next.done"][:, 0])
        assert ep.truncations[-1] and not ep.truncations[:-1].any() and not ep.terminations.any()
        for key, now, after in (
            ("observation", "observation.state", "next.observation.state"),
            ("achieved_goal", "observation.achieved_goal", "next.observation.achieved_goal"),
            ("desired_goal", "observation.desired_goal", "observation.desired_goal"),
        ):
            np.testing.assert_array_equal(ep.observations[key][:-1], want[now])
            np.testing.assert_array_equal(ep.observations[key][-1], want[after][-1])
        # infos: T + 1 rows, row 0 the reset's (zero), row t + 1 frame t's
        for info, column in (
            ("is_success", "next.success"),
            ("contact", "complementary_info.contact"),
            ("initial_sim_state", "complementary_info.initial_sim_state"),
            *((f"annotation.{v}.{c}", f"annotation.{v}.{c}") for v in VARIANTS for c in ("key_action", "reward")),
            ("annotation.orig.predicted_reward", "annotation.orig.predicted_reward"),
        ):
            assert ep.infos[info].shape == (T_LEN + 1, want[column].shape[1]), info
            np.testing.assert_array_equal(ep.infos[info][1:], want[column], err_msg=info)
            assert not ep.infos[info][0].any(), info


def test_the_export_names_its_source_and_is_the_same_bytes_twice(made, tmp_path):
    metadata = json.loads((made["out"] / "data/metadata.json").read_text())
    assert metadata["dataset_id"] == DATASET_ID and metadata["minari_version"].startswith("0.5")
    block = metadata["kaoffline"]
    assert block["provenance"] == json.loads((made["src"] / "meta/kaoffline.json").read_text())
    assert block["infos"]["annotation.final.reward"] == "annotation.final.reward"
    again = tmp_path / DATASET_ID
    convert(made["src"], again, to="minari")
    assert tree_bytes(again) == tree_bytes(made["out"])


@pytest.mark.parametrize("storage", ["arrow", "parquet", "hdf5"])
def test_the_round_trip_is_exact(made, tmp_path, storage):
    if storage == "hdf5":
        pytest.importorskip("h5py", reason="Minari's hdf5 storage needs h5py (uv sync --group peer)")
    mid = tmp_path / f"push-{storage}-v0"
    if storage == "arrow":
        mid = made["out"]
    else:
        convert(made["src"], mid, to="minari", storage=storage)
        assert json.loads((mid / "data/metadata.json").read_text())["data_format"] == storage
    back = tmp_path / "back" / made["src"].name  # the same name: the card names its folder
    assert convert(mid, back)["to"] == "lerobot"
    want, got = tree_bytes(made["src"]), tree_bytes(back)
    assert sorted(got) == sorted(want)
    for name in want:  # every file, the data's parquet and the card included, byte for byte
        assert got[name] == want[name], name
    a, b = _parquet(made["src"]), _parquet(back)
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    assert len(load_lerobot(back)) == EPISODES * T_LEN  # LeRobot's own reader loads it


def _foreign(path, obs_space=None, infos=True, rewards=None, data_format="arrow"):
    """A Minari dataset written by Minari's own `create_dataset_from_buffers`, of the source's values
    as a gymnasium-robotics Fetch env gives them (float64 observations), with a `success` info
    ((T + 1,) in hdf5; (T + 1, 1) in arrow, whose reader fails on a 1-D info)."""
    import minari
    from gymnasium import spaces
    from minari.data_collector.episode_buffer import EpisodeBuffer

    cols = _parquet(path)
    box = lambda n: spaces.Box(-np.inf, np.inf, (n,), np.float64)
    obs_space = obs_space or spaces.Dict({"observation": box(25), "achieved_goal": box(3), "desired_goal": box(3)})
    buffers = []
    for e in range(EPISODES):
        w = _episode(cols, e)
        obs = {
            "observation": np.concatenate([w["observation.state"], w["next.observation.state"][-1:]]),
            "achieved_goal": np.concatenate([w["observation.achieved_goal"], w["next.observation.achieved_goal"][-1:]]),
            "desired_goal": np.concatenate([w["observation.desired_goal"], w["observation.desired_goal"][-1:]]),
        }
        obs = {k: v.astype(np.float64) for k, v in obs.items()}
        if not isinstance(obs_space, spaces.Dict):
            obs = obs["observation"]
        success = np.concatenate([[[False]], w["next.success"]])
        buffers.append(
            EpisodeBuffer(
                observations=obs,
                actions=w["action"],
                rewards=(w["next.reward"][:, 0] if rewards is None else rewards).astype(np.float64),
                terminations=np.zeros(T_LEN, bool),
                truncations=w["next.done"][:, 0],
                infos={"success": success.reshape(-1) if data_format == "hdf5" else success} if infos else None,
            )
        )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Minari's notes on the author, permalink and description not given
        minari.create_dataset_from_buffers(
            "others/push-v0",
            buffers,
            observation_space=obs_space,
            action_space=spaces.Box(-1.0, 1.0, (4,), np.float32),
            data_format=data_format,
        )


@pytest.mark.parametrize(
    "infos,data_format", [(True, "arrow"), (False, "arrow"), (True, "hdf5")], ids=["success", "no-infos", "hdf5"]
)
def test_a_goal_env_dataset_minari_wrote_converts_to_lerobot(made, tmp_path, monkeypatch, infos, data_format):
    if data_format == "hdf5":
        pytest.importorskip("h5py", reason="Minari's hdf5 storage needs h5py (uv sync --group peer)")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))
    _foreign(made["src"], infos=infos, data_format=data_format)
    back = tmp_path / "back"
    assert convert(tmp_path / "datasets/others/push-v0", back)["to"] == "lerobot"
    want, got = _parquet(made["src"]), _parquet(back)
    for k in ("observation.state", "next.observation.achieved_goal", "action", "next.reward", "next.done"):
        np.testing.assert_array_equal(got[k], want[k], err_msg=k)
    # next.success from the `success` info, or without infos from the sparse reward (0 at the goal)
    np.testing.assert_array_equal(got["next.success"], want["next.success"] if infos else want["next.reward"] == 0)
    assert "complementary_info.contact" not in got and "annotation.orig.reward" not in got
    meta = json.loads((back / "meta/kaoffline.json").read_text())
    assert meta["source"] == {"format": "minari", "dataset_id": "others/push-v0"}
    assert len(load_lerobot(back)) == EPISODES * T_LEN


def test_bad_input_is_one_line_and_nothing_is_written(made, tmp_path, monkeypatch):
    from gymnasium import spaces

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes/todo.txt").write_text("mine")
    _foreign(made["src"], obs_space=spaces.Box(-np.inf, np.inf, (25,), np.float64))  # no goals
    flat = tmp_path / "datasets/others/push-v0"
    unsafe = tmp_path / "unsafe"  # spaces left out: Minari would gym.make the env spec to learn them
    shutil.copytree(made["out"], unsafe)
    metadata = json.loads((unsafe / "data/metadata.json").read_text())
    del metadata["observation_space"]
    (unsafe / "data/metadata.json").write_text(json.dumps(metadata))
    sparse = tmp_path / "sparse-01"  # Minari's 0 / 1 sparse rewards: not the contract's -1 / 0
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(sparse))
    _foreign(made["src"], rewards=np.ones(T_LEN))
    cases = [
        (tmp_path / "notes", {}, "neither a LeRobot dataset (meta/info.json), an MCAP recording (.mcap) nor a Minari"),
        (
            flat,
            {},
            "observation_space is Box(-inf, inf, (25,), float64), expected a Dict of observation, achieved_goal",
        ),
        (unsafe, {}, f"{unsafe / 'data/metadata.json'}: no field 'observation_space'"),
        (sparse / "others/push-v0", {}, "column 'next.reward' holds 1.0"),
        (made["src"], {"to": "minari", "dataset_id": "no version"}, "--dataset-id no version: expected Minari's"),
        (made["src"], {"to": "lerobot"}, "--to lerobot:"),
        (made["src"], {"storage": "hdf5"}, "--storage: only for --to minari"),
    ]
    for src, kw, words in cases:
        with pytest.raises(DataError, match=None) as e:
            convert(src, tmp_path / "out", **kw)
        assert words in str(e.value) and "\n" not in str(e.value), (words, str(e.value))
        assert not (tmp_path / "out").exists() and not list(tmp_path.glob(".out*"))
    # the command line: exit 2, one line, an existing OUT kept as it was
    before = tree_bytes(made["out"])
    r = ka("convert", made["src"], made["out"], "--to", "minari", check=False)
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        f"ka convert: error: {made['out']}: already exists; refusing to overwrite"
    ], r.stderr
    assert tree_bytes(made["out"]) == before


# -- d3rlpy (the `peer` dependency group) ----------------------------------------------------------
def _d3rlpy():
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            import d3rlpy
    except ImportError:
        pytest.skip("d3rlpy is not installed (`python3 -m uv sync --frozen --inexact --group peer`)")
    return d3rlpy


def test_d3rlpy_builds_its_dataset_from_our_export_and_trains_on_it(made):
    from kaoffline.data.minari_io import to_d3rlpy

    d3rlpy = _d3rlpy()
    cols = _parquet(made["src"])
    for reward in (None, "annotation.orig.reward"):
        dataset = to_d3rlpy(made["out"], reward=reward)
        assert len(dataset.episodes) == EPISODES
        for e, ep in enumerate(dataset.episodes):
            want = _episode(cols, e)
            obs = np.concatenate([want["observation.state"], want["observation.desired_goal"]], axis=1)
            np.testing.assert_array_equal(ep.observations, obs)
            np.testing.assert_array_equal(ep.actions, want["action"])
            np.testing.assert_array_equal(ep.rewards, want["next.reward" if reward is None else reward])
            assert not ep.terminated
    assert not np.array_equal(cols["next.reward"], cols["annotation.orig.reward"])  # the two reward columns differ
    for config in (d3rlpy.algos.TD3PlusBCConfig(batch_size=16), d3rlpy.algos.IQLConfig(batch_size=16)):
        algo = config.create(device="cpu:0")
        algo.build_with_dataset(dataset)
        batch = dataset.sample_transition_batch(16)
        losses = algo.update(batch)
        assert losses and all(np.isfinite(v) for v in losses.values()), losses
        assert algo.predict(batch.observations[:2]).shape == (2, 4)


def test_d3rlpys_get_minari_reads_our_export_and_shifts_the_later_episodes(made, minari_path):
    _d3rlpy()
    from d3rlpy.datasets import get_minari

    dataset, env = get_minari(DATASET_ID)  # d3rlpy's own path: minari.load_dataset, recover_environment
    assert env.spec.max_episode_steps == T_LEN and env.observation_space.shape == (28,)
    cols = _parquet(made["src"])
    aligned = []
    for e, ep in enumerate(dataset.episodes):
        want = _episode(cols, e)
        np.testing.assert_array_equal(ep.actions, want["action"])
        obs = np.concatenate([want["observation.state"], want["observation.desired_goal"]], axis=1)
        aligned.append(np.array_equal(ep.observations, obs))
    # d3rlpy 2.8.1 concatenates Minari's T + 1 observations against T actions: episode e starts e
    # steps late. When this fails, d3rlpy has fixed it and get_minari is fine to use.
    assert aligned == [True] + [False] * (EPISODES - 1)
