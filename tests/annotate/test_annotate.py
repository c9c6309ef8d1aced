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
    collect(
        CollectConfig(
            env_id="FetchSlide-v4",
            out=str(root / "slide"),
            episodes=24,
            policy="scripted",
            noise_std=0.1,
            seed=1,
            format="both",
        ),
        progress=False,
    )
    ka(
        "train",
        "predictor",
        "--dataset",
        root / "slide",
        "--out",
        root / "pred",
        "--epochs",
        "2",
        "--horizon",
        "50",
        "--no-progress",
    )
    return root


def test_annotated_dataset_loads_and_the_input_is_unchanged(slide, tmp_path):
    before = tree_bytes(slide / "slide")
    r = ka(
        "annotate",
        "--dataset",
        slide / "slide",
        "--predictor",
        slide / "pred",
        "--strategy",
        "ca1",
        "--out",
        tmp_path / "a",
    )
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
    meta = json.loads((tmp_path / "a" / "meta" / "kaoffline.json").read_text())
    d = meta["annotation"]["distribution_length"]
    assert (d, meta["annotation"]["min_nominations"]) == (5, 2)  # the defaults of `ka annotate`
    # per episode and variant, from the stored columns: the variant's sparse rewards (the final goal's
    # from the stored achieved goals), the key action of the stored table (the reference function)
    # and CA_1 around it; the key_action column one-hot at the key, credited = k-D+1 .. k
    found = {"orig": 0, "final": 0}
    for n in range(24):
        rows = np.flatnonzero(f["episode_index"] == n)
        rows = rows[np.argsort(f["frame_index"][rows])]
        assert len(rows) == 50
        ag2 = f["next.observation.achieved_goal"][rows].astype(np.float64)
        base = {
            "orig": f["next.reward"][rows, 0],
            "final": -(np.linalg.norm(ag2 - ag2[-1], axis=-1) > 0.05).astype(np.float32),
        }
        assert base["final"][-1] == 0.0
        for v, r in base.items():
            k = detect_key_action(f[f"annotation.{v}.predicted_reward"][rows], (r == 0).astype(np.float32), 2)
            where = f"{v} episode {n} key {k}"
            np.testing.assert_array_equal(
                f[f"annotation.{v}.reward"][rows, 0], r if k is None else assign_ca1(r, k, d), err_msg=where
            )
            one_hot = np.zeros(50, bool)
            credited = np.zeros(50, bool)
            if k is not None:
                found[v] += 1
                one_hot[k] = True
                credited[max(0, k - d + 1) : k + 1] = True
            np.testing.assert_array_equal(f[f"annotation.{v}.key_action"][rows, 0], one_hot, err_msg=where)
            np.testing.assert_array_equal(f[f"annotation.{v}.credited"][rows, 0], credited, err_msg=where)
    assert found["final"] > 0, found  # the check above saw key actions
    assert meta["annotation"]["summary"]["final"]["key_actions"] == found["final"]
    assert meta["annotation"]["summary"]["orig"]["key_actions"] == found["orig"]
    assert meta["kind"] == "annotated" and meta["annotation"]["strategy"] == "ca1"
    assert len(meta["annotation"]["predictor"]["sha256"]) == 64 and meta["annotation"]["source"]["fingerprint"]


def test_mcap_input_gives_the_same_annotation(slide, tmp_path):
    ka(
        "annotate",
        "--dataset",
        slide / "slide",
        "--predictor",
        slide / "pred",
        "--strategy",
        "ca2",
        "--out",
        tmp_path / "a",
    )
    ka(
        "annotate",
        "--dataset",
        slide / "slide" / "mcap",
        "--predictor",
        slide / "pred",
        "--strategy",
        "ca2",
        "--out",
        tmp_path / "b",
    )
    a, b = read_frames(tmp_path / "a"), read_frames(tmp_path / "b")
    # an MCAP recording is for viewing: it leaves out the simulator state at reset (replay reads the LeRobot dataset)
    from kaoffline.data.schema import SIM_STATE_KEY

    assert set(a) - set(b) == {SIM_STATE_KEY} and set(b) <= set(a)
    for key in b:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


# Six episodes of T = p = 50 worked by hand. The fake predictor's table for each (episode, variant)
# steps from 0 to 1 at input k: eq. 1 gives dP[t, j] = 1 iff t == k (j <= p - 2), so a success i >= k
# nominates k and a success i < k itself (all zeros, ties to the later t); min_nominations = 2.
# CA_1, D = 5: actions k, k-1, .., k-4 get 0, -0.2, -0.4, -0.6, -0.8, a reward already 0 stays.
STEP_T, STEP_P = 50, 50
ORIG_SUCCESS = [30, 30, 30, 49, None, None]  # next.reward is 0 from this step on (None: never)
ORIG_STEP = [25, 32, 2, 10, 5, 6]
FINAL_SUCCESS = [40, 45, 49, 0, 10, 25]  # the achieved goal reaches its last position at this step
FINAL_STEP = [38, 47, 20, 3, 12, 1]
# orig:  0: successes 30..49 all nominate 25 -> key 25: 21..25 get -0.8, -0.6, -0.4, -0.2, 0
#        1: 30, 31 nominate themselves, 32..49 nominate 32 -> key 32: 30..32 stay 0, 29 -0.6, 28 -0.8
#        2: all nominate 2 -> key 2: 2, 1, 0 get 0, -0.2, -0.4 (the window stops at the start)
#        3: one success (49) nominates 10 once -> below 2 nominations: no key, rewards stay
#        4, 5: never succeed -> no key, rewards stay
# final: 0: 40..49 nominate 38 -> key 38: 34..38 get -0.8, -0.6, -0.4, -0.2, 0
#        1: 45, 46 nominate themselves, 47..49 nominate 47 -> key 47: 45..47 stay 0, 44 -0.6, 43 -0.8
#        2: one success (49) -> no key
#        3: succeeds from step 0; 0..2 nominate themselves, 3..49 nominate 3 -> key 3: 0..3 all stay 0
#        4: 10, 11 nominate themselves, 12..49 nominate 12 -> key 12: 10..12 stay 0, 9 -0.6, 8 -0.8
#        5: 25..49 nominate 1 -> key 1: 1 gets 0, 0 gets -0.2
STEP_KEYS = {"orig": [25, 32, 2, -1, -1, -1], "final": [38, 47, -1, 3, 12, 1]}
STEP_CREDIT = {
    "orig": {
        0: {21: -0.8, 22: -0.6, 23: -0.4, 24: -0.2, 25: 0.0},
        1: {28: -0.8, 29: -0.6},
        2: {0: -0.4, 1: -0.2, 2: 0.0},
    },
    "final": {
        0: {34: -0.8, 35: -0.6, 36: -0.4, 37: -0.2, 38: 0.0},
        1: {43: -0.8, 44: -0.6},
        4: {8: -0.8, 9: -0.6},
        5: {0: -0.2, 1: 0.0},
    },
}


def step_episodes():
    rng = np.random.default_rng(0)
    e, t_len = len(ORIG_SUCCESS), STEP_T
    ep = {
        "observation.state": rng.random((e, t_len, 25)),
        "action": rng.random((e, t_len, 4)),
        "observation.desired_goal": np.tile([1.2, 0.7, 0.42], (e, t_len, 1)),
    }
    rewards = -np.ones((e, t_len, 1), np.float32)
    for n, f in enumerate(ORIG_SUCCESS):
        if f is not None:
            rewards[n, f:] = 0.0
    ep["next.reward"] = rewards
    ag = np.tile([1.0, 0.7, 0.42], (e, t_len, 1))
    for n, f in enumerate(FINAL_SUCCESS):
        ag[n, f:, 0] = 1.3 + 0.01 * n  # 0.3 away from before: the final goal is met from f on
    ep["next.observation.achieved_goal"] = ag
    return ep


def test_annotate_episodes_uses_the_core_and_leaves_failures_alone():
    ep = step_episodes()
    e, t_len = ep["action"].shape[:2]
    calls = []

    def predict_tables(s, g, a):
        np.testing.assert_array_equal(s, ep["observation.state"])
        np.testing.assert_array_equal(a, ep["action"])
        if np.array_equal(g, ep["observation.desired_goal"]):
            v = "orig"
        else:  # the hindsight goal: the episode's last next achieved goal, at every step
            np.testing.assert_array_equal(g, np.broadcast_to(ep["next.observation.achieved_goal"][:, -1:], g.shape))
            v = "final"
        calls.append(v)
        steps = np.array(ORIG_STEP if v == "orig" else FINAL_STEP)
        table = (np.arange(t_len)[None, :] >= steps[:, None]).astype(np.float32)
        return np.repeat(table[:, :, None], STEP_P, axis=2)

    cols, summary = annotate_episodes(ep, predict_tables, AnnotateConfig(strategy="ca1", distribution_length=5))
    assert sorted(calls) == ["final", "orig"]
    base = {"orig": ep["next.reward"][..., 0], "final": -np.ones((e, t_len), np.float32)}
    for n, f in enumerate(FINAL_SUCCESS):
        base["final"][n, f:] = 0.0
    for v in ("orig", "final"):
        expected = base[v].copy()
        for n, changes in STEP_CREDIT[v].items():
            for t, value in changes.items():
                expected[n, t] = value
        np.testing.assert_allclose(cols[f"annotation.{v}.reward"][..., 0], expected, rtol=0, atol=1e-7, err_msg=v)
        keys = np.array(STEP_KEYS[v])
        t = np.arange(t_len)[None, :]
        np.testing.assert_array_equal(cols[f"annotation.{v}.key_action"][..., 0], t == keys[:, None], err_msg=v)
        # the credited steps of CA_1: k-4 .. k (from 0), none without a key
        credited = (keys[:, None] >= 0) & (t <= keys[:, None]) & (t > keys[:, None] - 5)
        np.testing.assert_array_equal(cols[f"annotation.{v}.credited"][..., 0], credited, err_msg=v)
        assert cols[f"annotation.{v}.predicted_reward"].shape == (e, t_len, STEP_P)
        assert summary[v]["key_actions"] == int((keys >= 0).sum())
        assert summary[v]["keys"].tolist() == STEP_KEYS[v]
    assert summary["orig"]["successful_episodes"] == 4 and summary["orig"]["key_actions"] == 3
    assert summary["final"]["successful_episodes"] == 6 and summary["final"]["key_actions"] == 5
    # the reference functions agree with the hand-worked keys
    for n in range(e):
        table = np.repeat((np.arange(t_len) >= FINAL_STEP[n]).astype(np.float64)[:, None], STEP_P, axis=1)
        k = detect_key_action(table, (base["final"][n] == 0).astype(np.float32))
        assert (-1 if k is None else k) == STEP_KEYS["final"][n]


def test_key_action_accuracy():
    contact = np.zeros((3, 10), bool)
    contact[0, [2, 5]] = True
    contact[1, 7] = True
    acc = key_action_accuracy(np.array([6, 3, 4]), contact, np.array([True, True, True]))
    assert acc["episodes"] == 2 and acc["within_tolerance"] == 1 and acc["accuracy"] == 0.5
    assert acc["within_contact_span"] == 1  # episode 0: key 6 in [1, 6]; episode 1: key 3 not in [6, 8]


@pytest.mark.parametrize(
    "name, mutate, obs_dim, words",
    [
        ("size", lambda ep, f: None, 10, ["config.json", "observation.state", "10"]),
        ("columns", lambda ep, f: (f.pop("next.reward"), ep.pop("next.reward")), 25, ["next.reward"]),
        ("rewards", lambda ep, f: ep["next.reward"].__setitem__(slice(0, 2), 3.0), 25, ["next.reward", "two values"]),
        ("nan", lambda ep, f: ep["action"].__setitem__((3, 1), np.nan), 25, ["action", "NaN"]),
    ],
)
def test_bad_inputs_give_one_line_errors_and_write_nothing(slide, tmp_path, name, mutate, obs_dim, words):
    tiny_dataset(tmp_path / name, mutate, obs_dim, env_id="FetchSlide-v4")
    r = ka(
        "annotate",
        "--dataset",
        tmp_path / name,
        "--predictor",
        slide / "pred",
        "--strategy",
        "ca1",
        "--out",
        tmp_path / "out",
        check=False,
    )
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    for w in words:
        assert w in r.stderr, r.stderr
    assert not (tmp_path / "out").exists()


def test_existing_output_is_refused(slide, tmp_path):
    (tmp_path / "out").mkdir()
    r = ka(
        "annotate",
        "--dataset",
        slide / "slide",
        "--predictor",
        slide / "pred",
        "--strategy",
        "ca1",
        "--out",
        tmp_path / "out",
        check=False,
    )
    assert r.returncode == 2 and "already exists" in r.stderr
