"""Damaged and foreign files are one-line DataErrors naming the file, the field and what was
expected, from the reading function and from the commands (exit 2, nothing written).

Every damage is done to a copy of the committed sample dataset (or to files made here) in tmp_path.
"""

import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from kaoffline.data import DataError, read_frames, read_info, read_mcap, read_provenance
from kaoffline.data.validate import read_eval_episodes, read_eval_summary, read_json, read_safetensors

SAMPLE = Path(__file__).parents[2] / "datasets/sample-push-ca1"
EVAL = Path(__file__).parents[2] / "datasets/sample-evals/push-ca1-final-s0"
DATA = "data/chunk-000/file-000.parquet"
EPISODES = "meta/episodes/chunk-000/file-000.parquet"
T_LEN, N_EP = 50, 16  # the sample: 16 episodes of 50 steps


@pytest.fixture
def ds(tmp_path) -> Path:
    shutil.copytree(SAMPLE, tmp_path / "d")
    return tmp_path / "d"


def raises(fn, *words) -> str:
    """fn() raises a one-line DataError holding every word; its message."""
    with pytest.raises(DataError) as e:
        fn()
    msg = str(e.value)
    assert "\n" not in msg, msg
    for w in words:
        assert str(w) in msg, f"{w!r} not in {msg!r}"
    return msg


def truncate(path: Path, n: int) -> None:
    path.write_bytes(path.read_bytes()[:n])


def edit_json(path: Path, change) -> None:
    obj = json.loads(path.read_text())
    change(obj)
    path.write_text(json.dumps(obj))


def rewrite_column(path: Path, name: str, change, new_type=None) -> None:
    """Rewrite one column of a parquet file through numpy: change(values (N, ...)) -> new values
    (of the column's type, or of `new_type`)."""
    t = pq.read_table(path)
    col = t[name].combine_chunks()
    if pa.types.is_fixed_size_list(col.type):
        values = col.flatten().to_numpy(zero_copy_only=False).reshape(len(col), col.type.list_size)
        new = change(values.copy())
        arr = pa.FixedSizeListArray.from_arrays(pa.array(new.reshape(-1), col.type.value_type), new.shape[1])
    else:
        arr = pa.array(change(col.to_numpy(zero_copy_only=False).copy()), new_type or col.type)
    t = t.set_column(t.schema.get_field_index(name), name, arr)
    pq.write_table(t, path)


# -- the dataset reader ----------------------------------------------------------------------
def test_the_sample_reads_and_its_episode_index_agrees():
    frames = read_frames(SAMPLE)
    assert len(frames["index"]) == N_EP * T_LEN
    np.testing.assert_array_equal(frames["episode_index"], np.repeat(np.arange(N_EP), T_LEN))
    np.testing.assert_array_equal(frames["frame_index"], np.tile(np.arange(T_LEN), N_EP))


def test_a_truncated_data_file(ds):
    truncate(ds / DATA, 2048)
    raises(lambda: read_frames(ds), ds / DATA, "not a readable parquet file")


def test_info_json_features_not_an_object(ds):
    edit_json(ds / "meta/info.json", lambda i: i.update(features=5))
    raises(lambda: read_info(ds), ds / "meta/info.json", "'features'", "an integer (5)", "expected an object")


@pytest.mark.parametrize(
    "change, words",
    [
        (
            lambda i: i["features"].update({"action": {"dtype": "float32"}}),
            ["'features.action.shape'", "expected a list"],
        ),
        (lambda i: i["features"]["action"].update(dtype="video"), ["'features.action.dtype'", "'video'", "float32"]),
        (lambda i: i["features"]["action"].update(shape=[2, 2]), ["'features.action.shape'", "[2, 2]", "[n]"]),
        (lambda i: i.update(total_episodes="16"), ["'total_episodes'", "a string", "expected an integer"]),
        (lambda i: i.update(total_frames=-1), ["'total_frames'", "-1", "at least 0"]),
        (lambda i: i.update(fps=0), ["'fps'", "positive"]),
        (lambda i: i["features"].pop("episode_index"), ["'episode_index'", "every LeRobot dataset"]),
        (lambda i: i.update(codebase_version="v2.1"), ["'codebase_version'", "'v2.1'", "v3.0"]),
    ],
)
def test_info_json_fields(ds, change, words):
    edit_json(ds / "meta/info.json", change)
    raises(lambda: read_info(ds), ds / "meta/info.json", *words)


@pytest.mark.parametrize("name", ["meta/info.json", "meta/stats.json", "meta/kaoffline.json"])
def test_a_json_file_that_is_a_list(ds, name):
    (ds / name).write_text("[1, 2]")
    read = read_provenance if name.endswith("kaoffline.json") else read_frames
    raises(lambda: read(ds), ds / name, "holds a list", "expected an object")


def test_kaoffline_json_not_valid_json_and_fields_of_the_wrong_type(ds):
    (ds / "meta/kaoffline.json").write_text('{"env_id": "FetchPush-v4",')
    raises(lambda: read_provenance(ds), ds / "meta/kaoffline.json", "not valid JSON", "line 1")
    (ds / "meta/kaoffline.json").write_text(json.dumps({"env_id": 3}))
    raises(lambda: read_provenance(ds), "'env_id'", "an integer (3)", "expected a string")
    (ds / "meta/kaoffline.json").write_text(json.dumps({"annotation": {"variants": "orig"}}))
    raises(lambda: read_provenance(ds), "'annotation.variants'", "expected a list")


def test_stats_json_entries(ds):
    edit_json(ds / "meta/stats.json", lambda s: s.update(action=[0.0]))
    raises(lambda: read_frames(ds), ds / "meta/stats.json", "'action'", "expected an object")
    edit_json(ds / "meta/stats.json", lambda s: s.update(action={}, nothing={"min": [0]}))
    raises(lambda: read_frames(ds), ds / "meta/stats.json", "'nothing'", "not a feature")


def test_an_episode_index_replaced_by_junk(ds):
    (ds / EPISODES).write_bytes(b"junk" * 300)
    raises(lambda: read_frames(ds), ds / EPISODES, "not a readable parquet file")


def test_a_missing_episode_index(ds):
    (ds / EPISODES).unlink()
    raises(lambda: read_frames(ds), ds / "meta/episodes", "no parquet files", "16 episodes")


def test_a_data_column_missing(ds):
    t = pq.read_table(ds / DATA)
    pq.write_table(t.drop_columns(["action"]), ds / DATA)
    raises(lambda: read_frames(ds), ds / DATA, "no column 'action'", "fixed_size_list<float>[4]")


def test_a_column_not_in_the_features(ds):
    t = pq.read_table(ds / DATA)
    pq.write_table(t.append_column("extra", pa.array(np.zeros(t.num_rows))), ds / DATA)
    raises(lambda: read_frames(ds), ds / DATA, "column 'extra'", "not a feature")


def test_a_column_of_the_wrong_list_size(ds):
    rewrite_column(ds / DATA, "observation.state", lambda v: v[:, :24])
    raises(
        lambda: read_frames(ds, columns=["action"]),
        ds / DATA,
        "'observation.state'",
        "float>[24], expected fixed_size_list<float>[25]",
        "shape [25]",
    )


def test_a_column_of_the_wrong_dtype(ds):
    rewrite_column(ds / DATA, "next.success", lambda v: v.astype(np.int64), pa.int64())
    raises(lambda: read_frames(ds), ds / DATA, "'next.success'", "is int64", "expected bool")


def _episode_index(ds, change) -> None:
    t = pq.read_table(ds / EPISODES)
    cols = {k: t[k].to_numpy().copy() for k in ("length", "dataset_from_index", "dataset_to_index", "episode_index")}
    change(cols)
    for k, v in cols.items():
        t = t.set_column(t.schema.get_field_index(k), k, pa.array(v, pa.int64()))
    pq.write_table(t, ds / EPISODES)


def test_episode_lengths_that_do_not_match_the_data(ds):
    def shift(c):  # episode 0 one frame longer, episode 1 one shorter: the index itself is consistent
        c["length"][[0, 1]] += [1, -1]
        c["dataset_to_index"][0] += 1
        c["dataset_from_index"][1] += 1

    _episode_index(ds, shift)
    raises(lambda: read_frames(ds), ds / "data", "holds 50 frames of episode 0", "length in meta/episodes is 51")


def test_episode_lengths_that_do_not_sum_to_the_frames(ds):
    def longer(c):
        c["length"][-1] += 1
        c["dataset_to_index"][-1] += 1

    _episode_index(ds, longer)
    raises(lambda: read_frames(ds), ds / "meta/episodes", "dataset_to_index 801", "total_frames is 800")


@pytest.mark.parametrize(
    "change, words",
    [
        (lambda c: c["episode_index"].__setitem__(3, 2), ["episode 2 2 times", "0..15"]),
        (lambda c: c["length"].__setitem__(4, 0), ["episode 4 has length 0", "at least 1"]),
        (lambda c: c["dataset_from_index"].__setitem__(5, 7), ["episode 5 spans dataset_from_index 7", "length is 50"]),
    ],
)
def test_episode_index_fields(ds, change, words):
    _episode_index(ds, change)
    raises(lambda: read_frames(ds), "meta/episodes", *words)


def test_data_rows_that_info_json_does_not_count(ds):
    edit_json(ds / "meta/info.json", lambda i: i.update(total_frames=799))
    msg = raises(
        lambda: read_frames(ds), ds / "meta/episodes", "dataset_to_index 800", "meta/info.json total_frames is 799"
    )
    assert msg.startswith(f"{ds / 'meta/episodes'}: "), msg


def test_frame_index_out_of_place(ds):
    rewrite_column(ds / DATA, "frame_index", lambda v: np.where(np.arange(len(v)) == 60, 0, v))
    raises(lambda: read_frames(ds), ds / DATA, "'frame_index' holds 0 at frame 10 of episode 1")


@pytest.mark.parametrize(
    "column, row, value, words",
    [
        ("observation.state", 107, np.nan, ["NaN or inf", "episode 2, frame 7", "finite values"]),
        ("next.observation.achieved_goal", 3, np.inf, ["NaN or inf", "episode 0, frame 3"]),
        ("action", 51, 1.5, ["holds 1.5", "episode 1, frame 1", "[-1, 1]"]),
        ("next.reward", 799, 0.5, ["holds 0.5", "episode 15, frame 49", "two values -1 and 0"]),
        ("annotation.orig.predicted_reward", 0, 1.25, ["holds 1.25", "episode 0, frame 0", "[0, 1]"]),
    ],
)
def test_values_outside_the_contract(ds, column, row, value, words):
    def put(v):
        v = v.astype(np.float32)
        v[row, -1] = value
        return v

    rewrite_column(ds / DATA, column, lambda v: put(v.reshape(len(v), -1)).reshape(v.shape))
    raises(lambda: read_frames(ds), ds / DATA, repr(column), *words)


def test_checks_cost_little_next_to_the_read(ds):
    """The validated read returns the same arrays as pyarrow's own reader of the same file."""
    frames = read_frames(ds)
    t = pq.read_table(ds / DATA)
    np.testing.assert_array_equal(frames["action"], np.stack(t["action"].to_numpy(zero_copy_only=False)))
    np.testing.assert_array_equal(frames["next.reward"][:, 0], t["next.reward"].to_numpy())


# -- JSON, safetensors -------------------------------------------------------------------------
def test_read_json_names_what_is_wrong(tmp_path):
    p = tmp_path / "x.json"
    raises(lambda: read_json(p, missing="expected a thing"), p, "not found (expected a thing)")
    p.write_bytes(b"\xff\xfe")
    raises(lambda: read_json(p), p, "not valid JSON")
    p.write_text(json.dumps({"a": True}))
    raises(lambda: read_json(p, required={"a": int}), p, "'a'", "true or false", "expected an integer")
    raises(lambda: read_json(p, required={"b": float}), p, "no field 'b'", "expected a number")
    assert read_json(p, optional={"b": float}) == {"a": True}


def _safetensors(path: Path, tensors: dict) -> None:
    from safetensors.numpy import save_file

    save_file(tensors, str(path))


def test_read_safetensors_checks_the_header_before_the_data(tmp_path):
    p = tmp_path / "w.safetensors"
    _safetensors(p, {"w": np.ones((2, 3), np.float32), "b": np.array([1.0, np.nan], np.float32)})
    raises(
        lambda: read_safetensors(p, {"w": ((3, 2), "float32"), "b": ((2,), "float32")}, source="from x"),
        p,
        "'w'",
        "float32(2, 3)",
        "expected float32(3, 2) (from x)",
    )
    raises(lambda: read_safetensors(p, {"w": ((2, 3), "float32")}), p, "unexpected tensor 'b'")
    raises(
        lambda: read_safetensors(p, {"w": ((2, 3), "float32"), "b": ((2,), "float32"), "c": ((1,), "int64")}),
        p,
        "no tensor 'c'",
    )
    raises(lambda: read_safetensors(p, finite=True), p, "'b'", "NaN or inf")
    truncate(p, 100)
    raises(lambda: read_safetensors(p), p, "not a readable safetensors file")


# -- predictors, policies, checkpoints ---------------------------------------------------------
@pytest.fixture
def predictor(tmp_path) -> Path:
    from kaoffline.predictor.model import PredictorConfig, RewardPredictor, save_predictor

    save_predictor(RewardPredictor(PredictorConfig(obs_dim=25, horizon=50, env_id="FetchPush-v4")), tmp_path / "pred")
    return tmp_path / "pred"


def test_a_predictor_cut_to_100_bytes(predictor):
    from kaoffline.predictor import load_predictor

    truncate(predictor / "model.safetensors", 100)
    raises(lambda: load_predictor(predictor), predictor / "model.safetensors", "not a readable safetensors file")


def test_a_predictor_with_a_wrong_shaped_tensor(predictor):
    from safetensors.numpy import load_file

    from kaoffline.predictor import load_predictor

    t = load_file(str(predictor / "model.safetensors"))
    t["body.0.weight"] = np.zeros((64, 31), np.float32)  # 25 + 3 + 4 = 32 inputs
    _safetensors(predictor / "model.safetensors", t)
    raises(
        lambda: load_predictor(predictor),
        predictor / "model.safetensors",
        "'body.0.weight'",
        "float32(64, 31)",
        "expected float32(64, 32)",
        "config.json",
    )


def test_a_predictor_config_of_the_wrong_types(predictor):
    from kaoffline.predictor import load_predictor

    edit_json(predictor / "config.json", lambda c: c.update(horizon="50"))
    raises(lambda: load_predictor(predictor), predictor / "config.json", "'horizon'", "expected an integer")
    edit_json(predictor / "config.json", lambda c: c.update(horizon=0))
    raises(lambda: load_predictor(predictor), "'horizon' is 0", "at least 1")


def test_a_predictor_loads_bit_for_bit(predictor):
    import torch
    from safetensors.torch import load_file

    from kaoffline.predictor import load_predictor

    model, saved = load_predictor(predictor), load_file(str(predictor / "model.safetensors"))
    for k, v in model.state_dict().items():
        assert torch.equal(v, saved[k]), k


def _policy(folder: Path, obs=25, goal=3, hidden=8, action=4, norm=None, weight_scale=1.0, max_u=1.0) -> None:
    """A policy checkpoint of random weights; `norm` the normaliser (o_mean, o_std, g_mean, g_std), else 0 and 1."""
    rng = np.random.default_rng(0)
    folder.mkdir(parents=True)
    sizes = [obs + goal, hidden, hidden, action]
    t = {}
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        t[f"actor.{i}.weight"] = (weight_scale * rng.standard_normal((b, a))).astype(np.float32)
        t[f"actor.{i}.bias"] = (weight_scale * rng.standard_normal(b)).astype(np.float32)
    t.update(norm or dict(o_mean=np.zeros(obs), o_std=np.ones(obs), g_mean=np.zeros(goal), g_std=np.ones(goal)))
    _safetensors(folder / "policy.safetensors", t)
    (folder / "config.json").write_text(
        json.dumps(
            {
                "env_id": "FetchPush-v4",
                "obs_dim": obs,
                "goal_dim": goal,
                "action_dim": action,
                "hidden": hidden,
                "layers": 2,
                "max_u": max_u,
            }
        )
    )


def test_a_policy_reads_and_its_damage_is_one_line(tmp_path):
    """The forward pass, hand-written in the reference order (openai/baselines' DDPG+HER normalizer and actor): raw inputs
    clipped to +-clip_obs (200 by default), standardised by the normaliser, clipped to +-clip_norm (5),
    ReLU hidden layers, then max_u * tanh."""
    from safetensors.numpy import load_file

    from kaoffline.policies.trained import read_policy

    rng = np.random.default_rng(1)
    o_mean, o_std = rng.normal(0, 3, 25), rng.uniform(0.5, 2.0, 25)
    g_mean, g_std = rng.normal(0, 3, 3), rng.uniform(0.5, 2.0, 3)
    o_mean[0], o_std[0] = 199.0, 2.0  # 300 -> 200 (clip_obs) -> (200 - 199) / 2 = 0.5, inside +-5
    o_mean[1], o_std[1] = -198.5, 1.5  # -300 -> -200 -> (-200 + 198.5) / 1.5 = -1
    ck = tmp_path / "ck"
    _policy(ck, norm=dict(o_mean=o_mean, o_std=o_std, g_mean=g_mean, g_std=g_std), weight_scale=0.3, max_u=2.0)
    pi = read_policy(ck, "FetchPush-v4")
    t = load_file(str(ck / "policy.safetensors"))
    o = (o_mean + o_std * rng.uniform(-3, 3, 25))[None]
    g = (g_mean + g_std * rng.uniform(-3, 3, 3))[None]
    o[0, 0], o[0, 1] = 300.0, -300.0
    o[0, 2] = o_mean[2] + 7.5 * o_std[2]  # normalised 7.5 -> 5
    o[0, 3] = o_mean[3] - 6.0 * o_std[3]  # normalised -6 -> -5
    g[0, 1] = g_mean[1] + 9.0 * g_std[1]  # a goal too: 9 -> 5
    o, g = o.astype(np.float32), g.astype(np.float32)

    def forward(o, g, clip_obs=200.0, clip_norm=5.0):
        zo = np.minimum(
            np.maximum(
                (np.minimum(np.maximum(o.astype(np.float64), -clip_obs), clip_obs) - o_mean) / o_std, -clip_norm
            ),
            clip_norm,
        )
        zg = np.minimum(
            np.maximum(
                (np.minimum(np.maximum(g.astype(np.float64), -clip_obs), clip_obs) - g_mean) / g_std, -clip_norm
            ),
            clip_norm,
        )
        x = np.concatenate([zo, zg], axis=-1)
        for i in range(2):
            x = np.maximum(x @ t[f"actor.{i}.weight"].T.astype(np.float64) + t[f"actor.{i}.bias"], 0.0)
        return 2.0 * np.tanh(x @ t["actor.2.weight"].T.astype(np.float64) + t["actor.2.bias"])

    expected = forward(o, g)
    # the hand-worked normalised inputs the test relies on
    z = np.clip((np.clip(o[0, :4].astype(np.float64), -200, 200) - o_mean[:4]) / o_std[:4], -5, 5)
    np.testing.assert_allclose(z, [0.5, -1.0, 5.0, -5.0], rtol=0, atol=1e-5)
    got = pi.actions(o, g)
    assert got.shape == (1, 4) and got.dtype == np.float32
    np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-6)
    # each step of the path shows in the output, so the comparison above tells them apart
    assert np.abs(got).max() > 1.0 and np.abs(got).max() < 2.0  # scaled by max_u = 2, not saturated
    for skipped in (forward(o, g, clip_obs=np.inf), forward(o, g, clip_norm=np.inf), expected / 2.0):
        assert np.abs(skipped - expected).max() > 1e-3, skipped

    t["actor.1.weight"] = t["actor.1.weight"][:, :7]
    _safetensors(ck / "policy.safetensors", t)
    raises(lambda: read_policy(ck), ck / "policy.safetensors", "'actor.1.weight'", "(8, 7)", "expected (8, 8)")
    truncate(ck / "policy.safetensors", 100)
    raises(lambda: read_policy(ck), ck / "policy.safetensors", "not a readable safetensors file")
    (ck / "config.json").write_text("[]")
    raises(lambda: read_policy(ck), ck / "config.json", "holds a list")


def test_a_policy_of_other_sizes_than_its_config(tmp_path):
    from kaoffline.policies.trained import read_policy

    _policy(tmp_path / "ck", obs=10)
    edit_json(tmp_path / "ck/config.json", lambda c: c.update(obs_dim=25))
    raises(lambda: read_policy(tmp_path / "ck"), "policy.safetensors", "'o_mean'", "(10,)", "expected (25,)")


def test_a_damaged_trainer_state(tmp_path):
    from kaoffline.rl.checkpoint import CheckpointError, load_state, save_state

    save_state(tmp_path, {"epoch": 3, "w": np.arange(4.0)})
    state = load_state(tmp_path)
    assert state["epoch"] == 3 and state["w"].tolist() == [0.0, 1.0, 2.0, 3.0]
    hint = "start the run again in another --out"  # what the user is to do: the state cannot be resumed
    (tmp_path / "trainer.json").write_text('{"dict": 5}')
    with pytest.raises(CheckpointError) as e:  # the trainer's own error class, a DataError (one line, exit 2)
        load_state(tmp_path)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"{tmp_path / 'trainer.json'}: not a trainer state tree ("), msg
    assert msg.endswith(f"); {hint}"), msg
    (tmp_path / "trainer.json").write_text("{")
    msg = raises(lambda: load_state(tmp_path), tmp_path / "trainer.json", "not valid JSON", "line 1 column 2", hint)
    assert msg.startswith(f"{tmp_path / 'trainer.json'}: not valid JSON"), msg
    assert issubclass(CheckpointError, DataError)


def test_a_replay_chunk_of_the_wrong_shape(tmp_path):
    from kaoffline.rl.buffer import EpisodeBuffer
    from kaoffline.rl.checkpoint import CHUNK_FIELDS, load_buffer_chunks

    replay = EpisodeBuffer(obs_dim=10, capacity=500)
    arrays = {k: np.zeros((2, *replay.data[k].shape[1:]), replay.data[k].dtype) for k in CHUNK_FIELDS}
    arrays["o"] = np.zeros((2, 51, 9), np.float32)
    np.savez(tmp_path / "0000000000-0000000002.npz", **arrays)
    raises(
        lambda: load_buffer_chunks(tmp_path, replay, {"size": 2, "stored": 2, "chunks": [[0, 2]]}, None),
        "0000000000-0000000002.npz",
        "'o'",
        "float32(2, 51, 9)",
        "expected float32(2, 51, 10)",
    )
    arrays["o"] = np.full((2, 51, 10), np.nan, np.float32)
    np.savez(tmp_path / "0000000000-0000000002.npz", **arrays)
    raises(
        lambda: load_buffer_chunks(tmp_path, replay, {"size": 2, "stored": 2, "chunks": [[0, 2]]}, None), "'o'", "NaN"
    )
    raises(
        lambda: load_buffer_chunks(tmp_path, replay, {"size": 2, "stored": 2, "chunks": "x"}, None),
        "[first, stop] pairs",
    )


# -- MCAP, eval outputs ------------------------------------------------------------------------
@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    from kaoffline.data import convert

    root = tmp_path_factory.mktemp("rec")
    shutil.copytree(SAMPLE, root / "d")
    convert(root / "d", root / "one.mcap")
    return root / "one.mcap"


def test_an_mcap_recording_reads_back_and_a_truncated_one_is_one_line(recording, tmp_path):
    episodes, _, _ = read_mcap(recording)
    frames = read_frames(SAMPLE)
    assert len(episodes) == N_EP
    np.testing.assert_array_equal(episodes[3]["action"], frames["action"][3 * T_LEN : 4 * T_LEN])
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(recording.read_bytes()[: len(recording.read_bytes()) // 2])
    raises(lambda: read_mcap(bad), bad, "not a readable MCAP file")
    bad.write_bytes(b"\x89MCAP0\r\n" + b"junk" * 100)
    raises(lambda: read_mcap(bad), bad, "not a readable MCAP file")


def test_mcap_values_outside_the_contract(tmp_path):
    from kaoffline.data import collect_features, write_mcap

    features = collect_features(25)
    rng = np.random.default_rng(0)
    ep = {
        k: (np.zeros((5, 1), bool) if v["dtype"] == "bool" else rng.random((5, *v["shape"])).astype(np.float32))
        for k, v in features.items()
    }
    ep["next.reward"] = -np.ones((5, 1), np.float32)
    second = {k: v.copy() for k, v in ep.items()}
    second["observation.desired_goal"][2, 1] = np.nan
    write_mcap(tmp_path / "r.mcap", [ep, second], 0, features, {"env_id": "FetchPush-v4"})
    raises(
        lambda: read_mcap(tmp_path / "r.mcap"),
        tmp_path / "r.mcap",
        "'observation.desired_goal'",
        "NaN",
        "episode 1, frame 2",
    )


def test_eval_outputs(tmp_path):
    d = tmp_path / "e"
    shutil.copytree(EVAL, d)
    summary = read_eval_summary(d)
    assert read_eval_episodes(d, summary["n_episodes"])["success"].sum() == summary["successes"]
    edit_json(d / "eval.json", lambda e: e.pop("ci95"))
    raises(lambda: read_eval_summary(d), d / "eval.json", "no field 'ci95'")
    shutil.copy(EVAL / "eval.json", d / "eval.json")
    edit_json(d / "eval.json", lambda e: e["zones"]["near"].update(n_episodes="218"))
    msg = raises(
        lambda: read_eval_summary(d),
        d / "eval.json",
        "'zones.near.n_episodes'",
        'a string ("218")',
        "expected an integer",
    )
    assert msg.startswith(f"{d / 'eval.json'}: "), msg
    truncate(d / "episodes.npz", 200)
    raises(lambda: read_eval_episodes(d), d / "episodes.npz", "not a readable .npz")


# -- the commands --------------------------------------------------------------------------------
def one_line_exit_2(capsys, argv: list, *words) -> str:
    from kaoffline.cli.main import main

    rc = main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith(f"ka {argv[0]}: error: "), lines[0]
    for w in words:
        assert str(w) in lines[0], lines[0]
    return lines[0]


DAMAGES = {
    "data truncated": (lambda d: truncate(d / DATA, 2048), [DATA, "not a readable parquet file"]),
    "features 5": (
        lambda d: edit_json(d / "meta/info.json", lambda i: i.update(features=5)),
        ["info.json", "'features'"],
    ),
    "episodes junk": (lambda d: (d / EPISODES).write_bytes(b"junk" * 300), [EPISODES, "not a readable parquet file"]),
    "kaoffline.json junk": (
        lambda d: (d / "meta/kaoffline.json").write_text("{"),
        ["kaoffline.json", "not valid JSON"],
    ),
    "NaN observation": (
        lambda d: rewrite_column(
            d / DATA, "observation.state", lambda v: np.where(np.arange(v.size).reshape(v.shape) == 30, np.nan, v)
        ),
        ["'observation.state'", "NaN", "episode 0, frame 1"],
    ),
}


# `ka info` reads the counting columns only (not observations): their values are checked where read
@pytest.mark.parametrize("damage", [d for d in DAMAGES if d != "NaN observation"])
def test_ka_info_on_a_damaged_dataset(ds, capsys, damage):
    do, words = DAMAGES[damage]
    do(ds)
    one_line_exit_2(capsys, ["info", ds], *words)


@pytest.mark.parametrize("damage", list(DAMAGES))
def test_ka_annotate_on_a_damaged_dataset_writes_nothing(ds, predictor, tmp_path, capsys, damage):
    do, words = DAMAGES[damage]
    do(ds)
    out = tmp_path / "out"
    one_line_exit_2(
        capsys, ["annotate", "--dataset", ds, "--predictor", predictor, "--strategy", "ca1", "--out", out], *words
    )
    assert not out.exists() and not list(tmp_path.glob(".out*"))


def test_ka_annotate_with_a_damaged_predictor_writes_nothing(ds, predictor, tmp_path, capsys):
    truncate(predictor / "model.safetensors", 100)
    out = tmp_path / "out"
    one_line_exit_2(
        capsys,
        ["annotate", "--dataset", ds, "--predictor", predictor, "--strategy", "ca1", "--out", out],
        predictor / "model.safetensors",
        "not a readable safetensors file",
    )
    assert not out.exists() and not list(tmp_path.glob(".out*"))


def test_ka_eval_with_a_damaged_policy_writes_nothing(tmp_path, capsys):
    _policy(tmp_path / "ck")
    truncate(tmp_path / "ck/policy.safetensors", 100)
    out = tmp_path / "eval"
    one_line_exit_2(
        capsys,
        [
            "eval",
            "--policy",
            tmp_path / "ck",
            "--env",
            "FetchPush-v4",
            "--episodes",
            "2",
            "--out",
            out,
            "--no-progress",
        ],
        "policy.safetensors",
        "not a readable safetensors file",
    )
    assert not out.exists()


def test_ka_info_on_damaged_eval_and_predictor_folders(tmp_path, predictor, capsys):
    d = tmp_path / "e"
    shutil.copytree(EVAL, d)
    edit_json(d / "eval.json", lambda e: e.update(success_rate="high"))
    one_line_exit_2(capsys, ["info", d], "eval.json", "'success_rate'")
    edit_json(predictor / "config.json", lambda c: c.update(source={"datasets": [5]}))
    one_line_exit_2(capsys, ["info", predictor], "config.json", "'source.datasets.0'", "expected an object")
