"""`ka annotate --decisive` and the oracle strategies, against a plain step loop that knows nothing of
the replay module: restore the state at reset, step a_0..a_t, hold (or lift) to step 50, look at the
distance to the goal."""

import json

import numpy as np
import pytest
from conftest import ka, tiny_dataset, tree_bytes

from kaoffline.annotate import decisive_accuracy
from kaoffline.collect import CollectConfig, collect
from kaoffline.credit import CreditConfig, CreditError, assign_ca1, credit_episodes
from kaoffline.data import read_frames
from kaoffline.data.schema import SIM_STATE_KEY
from kaoffline.envs import make_env

T = 50


@pytest.fixture(scope="module")
def slide(tmp_path_factory):
    root = tmp_path_factory.mktemp("dec")
    collect(
        CollectConfig(
            env_id="FetchSlide-v4", out=str(root / "slide"), episodes=8, policy="scripted", noise_std=0.05, seed=3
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
    ka(
        "annotate",
        "--dataset",
        root / "slide",
        "--predictor",
        root / "pred",
        "--strategy",
        "ca1",
        "--decisive",
        "--out",
        root / "ann",
        "--no-progress",
    )
    return root


def _episodes(root, keys):
    f = read_frames(root)
    n = int(f["episode_index"].max()) + 1
    return {k: f[k].reshape(n, T, *f[k].shape[1:]) for k in keys}


def _ends_in_success(env, state, actions, t, goal, action):
    """a_0..a_t, then `action` to the last step, with FetchEnv.step; success under `goal`."""
    env.set_sim_state(state)
    for a in actions[: t + 1]:
        o, *_ = env.step(a)
    for _ in range(T - 1 - t):
        o, *_ = env.step(action)
    return float(np.linalg.norm(o["achieved_goal"] - goal)) < env.distance_threshold


def _earliest(env, state, actions, goal, action):
    return next(t for t in range(T) if _ends_in_success(env, state, actions, t, goal, action))


def test_decisive_columns_are_the_earliest_step_a_hold_still_wins(slide):
    ep = _episodes(
        slide / "ann",
        [
            SIM_STATE_KEY,
            "action",
            "next.success",
            "next.observation.achieved_goal",
            "annotation.orig.decisive",
            "annotation.final.decisive",
        ],
    )
    env = make_env("FetchSlide-v4")
    hold = np.zeros(4, np.float32)
    won = ep["next.success"][:, -1, 0]
    assert 0 < won.sum() < len(won)  # both kinds of episode are in the fixture
    checked_final = 0
    for e in range(len(won)):
        state, actions = ep[SIM_STATE_KEY][e, 0], ep["action"][e]
        orig = np.flatnonzero(ep["annotation.orig.decisive"][e, :, 0])
        if won[e]:
            assert orig.tolist() == [_earliest(env, state, actions, state[-3:], hold)]
        else:
            assert len(orig) == 0  # no decisive step where the episode does not end in success
        final = np.flatnonzero(ep["annotation.final.decisive"][e, :, 0])
        if checked_final < 3:  # the hindsight goal: where the object came to rest
            goal = ep["next.observation.achieved_goal"][e, -1].astype(np.float64)
            assert final.tolist() == [_earliest(env, state, actions, goal, hold)]
            checked_final += 1


def test_summary_counts_are_the_columns(slide):
    meta = json.loads((slide / "ann/meta/kaoffline.json").read_text())
    assert meta["annotation"]["decisive"]["continuation"] == "hold"
    ep = _episodes(
        slide / "ann",
        ["annotation.orig.key_action", "annotation.orig.decisive", "next.success", "complementary_info.contact"],
    )
    key, dec = (ep[f"annotation.orig.{c}"][..., 0] for c in ("key_action", "decisive"))
    both = key.any(axis=1) & dec.any(axis=1)
    diff = np.argmax(key, axis=1)[both] - np.argmax(dec, axis=1)[both]
    s = meta["annotation"]["summary"]["orig"]["decisive_accuracy"]
    assert s["episodes"] == int(dec.any(axis=1).sum()) and s["with_key_action"] == int(both.sum())
    assert s["exact"] == int((diff == 0).sum()) and s["within_tolerance"] == int((abs(diff) <= 1).sum())
    assert sum(s["key_minus_decisive"].values()) == both.sum()
    contact = ep["complementary_info.contact"][..., 0]
    last = T - 1 - np.argmax(contact[:, ::-1], axis=1)
    touched = dec.any(axis=1) & contact.any(axis=1)
    agree = touched & (abs(np.argmax(dec, axis=1) - last) <= 1)
    assert s["contact"]["episodes"] == touched.sum() and s["contact"]["decisive_within_last_contact"] == agree.sum()
    assert "against the decisive step (`hold` continuation" in (slide / "ann/README.md").read_text()


def test_workers_and_reruns_give_the_same_bytes_and_lift_is_its_own_answer(slide, tmp_path):
    ka(
        "annotate",
        "--dataset",
        slide / "slide",
        "--predictor",
        slide / "pred",
        "--strategy",
        "ca1",
        "--decisive",
        "--workers",
        "2",
        "--out",
        tmp_path / "w2",
        "--no-progress",
    )
    a, b = tree_bytes(tmp_path / "w2"), tree_bytes(slide / "ann")
    data = [k for k in a if k.startswith("data/")]
    assert data and set(a) == set(b) and all(a[k] == b[k] for k in data)  # the names (repo id) differ, not the data
    meta = [json.loads((r / "meta/kaoffline.json").read_text())["annotation"] for r in (tmp_path / "w2", slide / "ann")]
    assert meta[0] == meta[1]
    ka(
        "annotate",
        "--dataset",
        slide / "slide",
        "--predictor",
        slide / "pred",
        "--strategy",
        "ca1",
        "--decisive",
        "--continuation",
        "lift",
        "--out",
        tmp_path / "lift",
        "--no-progress",
    )
    ep = _episodes(tmp_path / "lift", [SIM_STATE_KEY, "action", "next.success", "annotation.orig.decisive"])
    e = int(np.flatnonzero(ep["next.success"][:, -1, 0])[0])
    got = np.flatnonzero(ep["annotation.orig.decisive"][e, :, 0]).tolist()
    state = ep[SIM_STATE_KEY][e, 0]
    assert got == [
        _earliest(make_env("FetchSlide-v4"), state, ep["action"][e], state[-3:], np.array([0, 0, 1, 0], np.float32))
    ]
    meta = json.loads((tmp_path / "lift/meta/kaoffline.json").read_text())
    assert meta["annotation"]["decisive"]["continuation"] == "lift"


def test_the_oracle_credits_the_decisive_step_with_ca1(slide, tmp_path):
    ka(
        "annotate",
        "--dataset",
        slide / "slide",
        "--predictor",
        slide / "pred",
        "--strategy",
        "oracle-ca1",
        "--distribution-length",
        "4",
        "--out",
        tmp_path / "o",
        "--no-progress",
    )
    ep = _episodes(
        tmp_path / "o",
        [
            "annotation.orig.key_action",
            "annotation.orig.decisive",
            "annotation.orig.reward",
            "next.reward",
            "annotation.final.key_action",
            "annotation.final.decisive",
        ],
    )
    for v in ("orig", "final"):
        np.testing.assert_array_equal(ep[f"annotation.{v}.key_action"], ep[f"annotation.{v}.decisive"])
    keyed = 0
    for e in range(len(ep["next.reward"])):
        flags = ep["annotation.orig.decisive"][e, :, 0]
        rewards = ep["next.reward"][e, :, 0]
        if flags.any():  # the paper's CA_1 (eq. 2), one episode at a time, around the decisive step
            np.testing.assert_array_equal(
                ep["annotation.orig.reward"][e, :, 0], assign_ca1(rewards, int(np.argmax(flags)), 4)
            )
            keyed += 1
        else:
            np.testing.assert_array_equal(ep["annotation.orig.reward"][e, :, 0], rewards)
    assert keyed > 0
    # it trains offline from the annotation, with no predictor
    ka(
        "train",
        "policy",
        "--env",
        "FetchSlide-v4",
        "--mode",
        "offline",
        "--her",
        "final",
        "--ca",
        "oracle-ca1",
        "--distribution-length",
        "4",
        "--dataset",
        tmp_path / "o",
        "--out",
        tmp_path / "run",
        "--epochs",
        "1",
        "--cycles",
        "1",
        "--batches",
        "2",
        "--test-episodes",
        "1",
        "--no-progress",
    )
    assert (tmp_path / "run/progress.csv").exists()


def test_oracle_ca2_credits_from_the_decisive_step_under_both_goals(slide, tmp_path):
    from kaoffline.credit import assign_ca2

    ka(
        "annotate",
        "--dataset",
        slide / "slide",
        "--predictor",
        slide / "pred",
        "--strategy",
        "oracle-ca2",
        "--out",
        tmp_path / "o2",
        "--no-progress",
    )
    ep = _episodes(
        tmp_path / "o2",
        [
            "next.reward",
            "next.observation.achieved_goal",
            *(f"annotation.{v}.{c}" for v in ("orig", "final") for c in ("decisive", "key_action", "reward")),
        ],
    )
    # the hindsight goal's rewards, from the distances (Fetch's 0.05 m)
    final = ep["next.observation.achieved_goal"][:, -1:, :]
    dist = np.linalg.norm(ep["next.observation.achieved_goal"] - final, axis=-1)
    rewards = {"orig": ep["next.reward"][..., 0], "final": np.where(dist < 0.05, 0.0, -1.0).astype(np.float32)}
    for v in ("orig", "final"):
        np.testing.assert_array_equal(ep[f"annotation.{v}.key_action"], ep[f"annotation.{v}.decisive"])
        for e in range(len(rewards[v])):
            flags = ep[f"annotation.{v}.decisive"][e, :, 0]
            want = assign_ca2(rewards[v][e], int(np.argmax(flags)), None) if flags.any() else rewards[v][e]
            np.testing.assert_array_equal(ep[f"annotation.{v}.reward"][e, :, 0], want, err_msg=f"{v} {e}")


def test_a_dataset_that_replays_differently_is_refused_naming_episode_and_step(slide, tmp_path):
    """One observation changed in the recording: the replay no longer reproduces it from that step."""
    import shutil

    import pyarrow.parquet as pq

    src = tmp_path / "edited"
    shutil.copytree(slide / "slide", src)
    f = read_frames(src)
    won = np.flatnonzero(f["next.success"][:, 0] & (f["frame_index"] == 49))
    e = int(f["episode_index"][won[0]])
    path = next((src / "data").rglob("*.parquet"))
    table = pq.read_table(path)
    states = table.column("observation.state").to_pylist()
    row = int(np.flatnonzero((f["episode_index"] == e) & (f["frame_index"] == 3))[0])
    states[row] = [states[row][0] + 1e-3, *states[row][1:]]
    import pyarrow as pa

    col = table.schema.get_field_index("observation.state")
    table = table.set_column(col, table.schema.field(col), pa.array(states, type=table.schema.field(col).type))
    pq.write_table(table, path)
    r = ka(
        "annotate",
        "--dataset",
        src,
        "--predictor",
        slide / "pred",
        "--strategy",
        "ca1",
        "--decisive",
        "--out",
        tmp_path / "out",
        check=False,
    )
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert f"episode {e} replays differently from step 3" in r.stderr
    assert not (tmp_path / "out").exists()


def test_credit_episodes_refuses_an_oracle_without_decisive_steps():
    with pytest.raises(CreditError, match="oracle-ca2.*decisive"):
        credit_episodes({}, None, CreditConfig(strategy="oracle-ca2"))


def test_decisive_accuracy_hand_worked():
    keys = np.array([10, 12, -1, 30, 7])
    decisive = np.array([10, 10, 20, -1, 8])
    contact = np.zeros((5, 50), bool)
    contact[0, 5:11] = True  # last contact 10: decisive agrees
    contact[1, 3:6] = True  # last contact 5: decisive 10 does not
    contact[4, 2:9] = True  # last contact 8: agrees, key 7 within 1
    eligible = np.array([True, True, True, True, True])
    s = decisive_accuracy(keys, decisive, contact, eligible)
    # episodes with a decisive step: 0, 1, 2, 4; with a key action too: 0, 1, 4 (diffs 0, 2, -1)
    assert (s["episodes"], s["with_key_action"], s["exact"], s["within_tolerance"]) == (4, 3, 1, 2)
    assert s["key_minus_decisive"] == {"-1": 1, "0": 1, "2": 1}
    c = s["contact"]
    assert (c["episodes"], c["with_key_action"], c["decisive_within_last_contact"]) == (3, 3, 2)
    # key vs last contact (10, 5, 8): 10 yes, 12 no, 7 yes; key vs decisive: 0, 2, -1 -> yes, no, yes
    assert (c["key_within_last_contact"], c["key_within_decisive"]) == (2, 2) and c["key_accuracy"] == 2 / 3
    assert c["decisive_minus_last_contact"] == {"0": 2, "5": 1}


@pytest.mark.parametrize(
    "case",
    ["no-state", "mcap", "online-oracle", "oracle-on-ca1-dataset", "oracle-unannotated", "workers", "predictor-env"],
)
def test_bad_inputs_give_one_line_and_write_nothing(slide, tmp_path, case):
    out = tmp_path / "out"
    pred, data, extra = slide / "pred", slide / "slide", []
    if case == "no-state":
        tiny_dataset(tmp_path / "old", env_id="FetchSlide-v4")
        args, words = (
            ["annotate", "--dataset", tmp_path / "old", "--strategy", "ca1", "--decisive"],
            [SIM_STATE_KEY, "ka collect"],
        )
    elif case == "mcap":
        collect(
            CollectConfig(
                env_id="FetchSlide-v4", out=str(tmp_path / "m"), episodes=2, policy="scripted", seed=0, format="mcap"
            ),
            progress=False,
        )
        m = tmp_path / "m"
        mcap = m if m.is_file() else next(m.rglob("*.mcap"))
        args, words = ["annotate", "--dataset", mcap, "--strategy", "oracle-ca1"], ["MCAP", "simulator state"]
    elif case == "online-oracle":
        args, words = (
            [
                "train",
                "policy",
                "--env",
                "FetchSlide-v4",
                "--ca",
                "oracle-ca1",
                "--her",
                "final",
                "--dataset",
                slide / "ann",
                "--epochs",
                "1",
            ],
            ["--ca oracle-ca1", "--mode offline"],
        )
    elif case == "oracle-on-ca1-dataset":
        args, words = (
            [
                "train",
                "policy",
                "--env",
                "FetchSlide-v4",
                "--mode",
                "offline",
                "--ca",
                "oracle-ca1",
                "--her",
                "final",
                "--dataset",
                slide / "ann",
                "--epochs",
                "1",
            ],
            ["annotation.strategy", "oracle-ca1"],
        )
    elif case == "oracle-unannotated":
        args, words = (
            [
                "train",
                "policy",
                "--env",
                "FetchSlide-v4",
                "--mode",
                "offline",
                "--ca",
                "oracle-ca1",
                "--her",
                "final",
                "--dataset",
                slide / "slide",
                "--epochs",
                "1",
            ],
            ["annotation.orig.reward", "ka annotate", "--strategy oracle-ca1"],
        )
    elif case == "workers":
        args, words = (
            ["annotate", "--dataset", data, "--strategy", "ca1", "--decisive", "--workers", "0"],
            ["--workers"],
        )
    else:
        ka(
            "collect",
            "--env",
            "FetchPush-v4",
            "--policy",
            "random",
            "--episodes",
            "2",
            "--seed",
            "0",
            "--out",
            tmp_path / "push",
        )
        args, words = (
            ["annotate", "--dataset", tmp_path / "push", "--strategy", "ca1", "--decisive"],
            ["env_id", "FetchSlide-v4", "FetchPush-v4"],
        )
    if args[0] == "annotate":
        extra = ["--predictor", pred]
    r = ka(*args, *extra, "--out", out, check=False)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    for w in words:
        assert w in r.stderr, r.stderr
    assert not out.exists() and not list(tmp_path.glob(".out*"))
