import json

import numpy as np
import pytest

from conftest import ka, load_lerobot, tiny_dataset, tree_bytes
from kaoffline.annotate import AnnotateConfig, annotate_episodes, key_action_accuracy
from kaoffline.collect import CollectConfig, collect
from kaoffline.credit import assign_ca1, detect_key_action
from kaoffline.data import read_frames


@pytest.fixture(scope="module")
def slide(tmp_path_factory):
    root = tmp_path_factory.mktemp("ann")
    collect(CollectConfig(env_id="FetchSlide-v4", out=str(root / "slide"), episodes=24, policy="scripted", noise_std=0.1,
                          seed=1, format="both"), progress=False)
    ka("train", "predictor", "--dataset", root / "slide", "--out", root / "pred", "--epochs", "2", "--horizon", "50",
       "--no-progress")
    return root


def test_annotated_dataset_loads_and_the_input_is_unchanged(slide, tmp_path):
    before = tree_bytes(slide / "slide")
    r = ka("annotate", "--dataset", slide / "slide", "--predictor", slide / "pred", "--strategy", "ca1", "--out", tmp_path / "a")
    assert "key actions" in r.stdout
    assert tree_bytes(slide / "slide") == before
    ds = load_lerobot(tmp_path / "a")
    assert ds.num_episodes == 24
    item = ds[10]
    assert item["annotation.orig.predicted_reward"].shape == (50,) and item["annotation.final.reward"].shape == ()
    f = read_frames(tmp_path / "a")
    src = read_frames(slide / "slide")
    for key in src:
        np.testing.assert_array_equal(f[key], src[key], err_msg=key)
    # final variant: every episode succeeds at its last step by construction, so rewards only rise
    assert (f["annotation.final.reward"] >= src["next.reward"] - 1.0).all()
    key_rows = f["annotation.final.key_action"][:, 0]
    assert np.bincount(f["episode_index"][key_rows], minlength=24).max() <= 1  # at most one key action per episode
    meta = json.loads((tmp_path / "a" / "meta" / "kaoffline.json").read_text())
    assert meta["kind"] == "annotated" and meta["annotation"]["strategy"] == "ca1"
    assert len(meta["annotation"]["predictor"]["sha256"]) == 64 and meta["annotation"]["source"]["fingerprint"]


def test_mcap_input_gives_the_same_annotation(slide, tmp_path):
    ka("annotate", "--dataset", slide / "slide", "--predictor", slide / "pred", "--strategy", "ca2", "--out", tmp_path / "a")
    ka("annotate", "--dataset", slide / "slide" / "mcap", "--predictor", slide / "pred", "--strategy", "ca2", "--out", tmp_path / "b")
    a, b = read_frames(tmp_path / "a"), read_frames(tmp_path / "b")
    # an MCAP recording is for viewing: it leaves out the simulator state at reset (replay reads the LeRobot dataset)
    from kaoffline.data.schema import SIM_STATE_KEY

    assert set(a) - set(b) == {SIM_STATE_KEY} and set(b) <= set(a)
    for key in b:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def test_annotate_episodes_uses_the_core_and_leaves_failures_alone():
    rng = np.random.default_rng(0)
    e, t_len, p = 6, 50, 50
    ep = {"observation.state": rng.random((e, t_len, 25)), "action": rng.random((e, t_len, 4)),
          "observation.desired_goal": np.tile([1.2, 0.7, 0.42], (e, t_len, 1)),
          "next.observation.achieved_goal": np.tile([1.0, 0.7, 0.42], (e, t_len, 1))}
    rewards = -np.ones((e, t_len, 1), np.float32)
    rewards[:3, 30:] = 0.0  # three successful episodes
    ep["next.reward"] = rewards
    tables = rng.random((e, t_len, p))
    cols, summary = annotate_episodes(ep, lambda s, g, a: tables, AnnotateConfig(strategy="ca1", distribution_length=5))
    for n in range(e):
        r = rewards[n, :, 0]
        k = detect_key_action(tables[n], (r == 0).astype(np.float32)) if n < 3 else None
        expected = r if k is None else assign_ca1(r, k, 5)
        np.testing.assert_array_equal(cols["annotation.orig.reward"][n, :, 0], expected)
    assert summary["orig"]["successful_episodes"] == 3


def test_key_action_accuracy():
    contact = np.zeros((3, 10), bool)
    contact[0, [2, 5]] = True
    contact[1, 7] = True
    acc = key_action_accuracy(np.array([6, 3, 4]), contact, np.array([True, True, True]))
    assert acc["episodes"] == 2 and acc["within_tolerance"] == 1 and acc["accuracy"] == 0.5
    assert acc["within_contact_span"] == 1  # episode 0: key 6 in [1, 6]; episode 1: key 3 not in [6, 8]


@pytest.mark.parametrize("name, mutate, obs_dim, words", [
    ("size", lambda ep, f: None, 10, ["config.json", "observation.state", "10"]),
    ("columns", lambda ep, f: (f.pop("next.reward"), ep.pop("next.reward")), 25, ["next.reward"]),
    ("rewards", lambda ep, f: ep["next.reward"].__setitem__(slice(0, 2), 3.0), 25, ["next.reward", "two values"]),
    ("nan", lambda ep, f: ep["action"].__setitem__((3, 1), np.nan), 25, ["action", "NaN"]),
])
def test_bad_inputs_give_one_line_errors_and_write_nothing(slide, tmp_path, name, mutate, obs_dim, words):
    tiny_dataset(tmp_path / name, mutate, obs_dim, env_id="FetchSlide-v4")
    r = ka("annotate", "--dataset", tmp_path / name, "--predictor", slide / "pred", "--strategy", "ca1",
           "--out", tmp_path / "out", check=False)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    for w in words:
        assert w in r.stderr, r.stderr
    assert not (tmp_path / "out").exists()


def test_existing_output_is_refused(slide, tmp_path):
    (tmp_path / "out").mkdir()
    r = ka("annotate", "--dataset", slide / "slide", "--predictor", slide / "pred", "--strategy", "ca1",
           "--out", tmp_path / "out", check=False)
    assert r.returncode == 2 and "already exists" in r.stderr
