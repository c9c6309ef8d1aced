import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import ka, load_lerobot, tree_bytes

from kaoffline.collect import CollectConfig, collect
from kaoffline.data import frames_to_episodes, read_frames, read_provenance
from kaoffline.envs import compute_reward

FLUSH_WAIT_S = 300  # generous: the first flush of a loaded machine's child can take minutes


def wait_for_flush(proc: subprocess.Popen, out: Path, n_files: int, timeout: float = FLUSH_WAIT_S) -> None:
    """Wait until `out` holds `n_files` parquet files; fail (and end the child) if it does not in time,
    rather than signal a child that has written nothing yet."""
    deadline = time.monotonic() + timeout
    while len(list((out / "data").glob("*/*.parquet"))) < n_files:
        if proc.poll() is not None:
            pytest.fail(
                f"collect exited (code {proc.returncode}) before writing {n_files} parquet file(s) under {out / 'data'}"
            )
        if time.monotonic() > deadline:
            proc.kill()
            proc.wait()
            pytest.fail(f"no flush within {timeout:.0f} s: fewer than {n_files} parquet file(s) under {out / 'data'}")
        time.sleep(0.02)


@pytest.fixture(scope="module")
def push_dataset(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("collect") / "push"
    collect(
        CollectConfig(
            env_id="FetchPush-v4",
            out=str(out),
            episodes=12,
            policy="scripted",
            seed=3,
            noise_std=0.1,
            flush_every=5,
            format="both",
        ),
        progress=False,
    )
    return out


def test_loads_with_plain_lerobot_dataset(push_dataset):
    ds = load_lerobot(push_dataset)
    assert ds.num_episodes == 12 and len(ds) == 12 * 50
    item = ds[57]
    assert item["observation.state"].shape == (25,) and item["action"].shape == (4,)
    assert int(item["episode_index"]) == 1 and int(item["frame_index"]) == 7
    assert ds.meta.fps == 25
    assert read_provenance(push_dataset)["env_id"] == "FetchPush-v4"
    # what LeRobot reads equals what our reader reads
    frames = read_frames(push_dataset)
    np.testing.assert_array_equal(
        ds.hf_dataset.with_format("numpy")[:]["next.observation.state"], frames["next.observation.state"]
    )


def test_rewards_and_transitions_are_consistent(push_dataset):
    f = read_frames(push_dataset)
    np.testing.assert_array_equal(
        f["next.reward"][:, 0], compute_reward(f["next.observation.achieved_goal"], f["observation.desired_goal"])
    )
    for ep in frames_to_episodes(f, f.keys()):
        np.testing.assert_array_equal(ep["next.observation.state"][:-1], ep["observation.state"][1:])
        np.testing.assert_array_equal(ep["next.observation.achieved_goal"][:-1], ep["observation.achieved_goal"][1:])
        assert ep["next.done"][:, 0].tolist() == [False] * 49 + [True]
        assert (ep["observation.desired_goal"] == ep["observation.desired_goal"][0]).all()
    assert f["next.success"].any() and f["complementary_info.contact"].any()


def test_same_seed_same_bytes_whatever_the_workers(tmp_path):
    kw = dict(env_id="FetchPush-v4", episodes=10, policy="random", seed=7, flush_every=4, format="both")
    # one folder name (the dataset card is titled by it), three parents
    collect(CollectConfig(out=str(tmp_path / "a/ds"), workers=1, **kw), progress=False)
    collect(CollectConfig(out=str(tmp_path / "b/ds"), workers=2, **kw), progress=False)
    collect(CollectConfig(out=str(tmp_path / "c/ds"), workers=1, **{**kw, "seed": 8}), progress=False)
    a, b, c = (tree_bytes(tmp_path / x / "ds") for x in "abc")
    assert "README.md" in a
    assert a == b
    assert "mcap/episodes-000004.mcap" in a  # the MCAP recording is byte-identical too
    assert a["data/chunk-000/file-000.parquet"] != c["data/chunk-000/file-000.parquet"]


def test_resume_continues_to_the_requested_count(tmp_path):
    kw = dict(env_id="FetchPush-v4", policy="random", seed=1, flush_every=3)
    collect(CollectConfig(out=str(tmp_path / "r"), episodes=5, **kw), progress=False)
    collect(CollectConfig(out=str(tmp_path / "r"), episodes=9, **kw), progress=False)
    collect(CollectConfig(out=str(tmp_path / "full"), episodes=9, **kw), progress=False)
    r, full = read_frames(tmp_path / "r"), read_frames(tmp_path / "full")
    for key in full:
        np.testing.assert_array_equal(r[key], full[key], err_msg=key)


def test_mcap_only_recording_resumes_to_the_requested_count(tmp_path):
    from kaoffline.data import read_mcap
    from kaoffline.data.mcap_io import mcap_summary

    kw = dict(env_id="FetchPush-v4", policy="random", seed=1, flush_every=3, format="mcap")
    collect(CollectConfig(out=str(tmp_path / "r"), episodes=5, **kw), progress=False)
    collect(CollectConfig(out=str(tmp_path / "r"), episodes=9, **kw), progress=False)
    collect(CollectConfig(out=str(tmp_path / "full"), episodes=9, **kw), progress=False)
    assert mcap_summary(tmp_path / "r")[1] == 9
    resumed, full = read_mcap(tmp_path / "r")[0], read_mcap(tmp_path / "full")[0]
    assert len(resumed) == len(full) == 9
    for a, b in zip(resumed, full):
        for key in a:
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def test_kill_9_then_resume_gives_exactly_n_whole_episodes(tmp_path):
    out = tmp_path / "killed"
    args = [
        "collect",
        "--env",
        "FetchPush-v4",
        "--episodes",
        "60",
        "--seed",
        "2",
        "--out",
        out,
        "--flush-every",
        "4",
        "--no-progress",
    ]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "kaoffline.cli.main", *map(str, args)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    wait_for_flush(proc, out, 2)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    partial = load_lerobot(out)
    assert 0 < partial.num_episodes < 60 and partial.num_episodes % 4 == 0
    assert len(partial) == 50 * partial.num_episodes
    ka(*args)
    ds = load_lerobot(out)
    assert ds.num_episodes == 60 and len(ds) == 3000
    f = read_frames(out)
    assert np.bincount(f["episode_index"]).tolist() == [50] * 60
    assert (f["index"] == np.arange(3000)).all()


def test_ctrl_c_keeps_every_completed_episode_then_resume(tmp_path):
    out = tmp_path / "interrupted"
    # enough episodes that the child cannot finish before the signal on a loaded machine (80 once did)
    args = [
        "collect",
        "--env",
        "FetchPush-v4",
        "--episodes",
        "200",
        "--seed",
        "4",
        "--out",
        out,
        "--flush-every",
        "7",
        "--no-progress",
    ]
    # the child starts with Ctrl-C's default action whatever this process inherited or set (an
    # ignored SIGINT is inherited across exec, and Python then installs no KeyboardInterrupt)
    proc = subprocess.Popen(
        [sys.executable, "-m", "kaoffline.cli.main", *map(str, args)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    wait_for_flush(proc, out, 1)
    time.sleep(0.3)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "interrupted" in err
    partial = load_lerobot(out)
    assert 7 <= partial.num_episodes < 200 and len(partial) == 50 * partial.num_episodes
    ka(*args)
    f = read_frames(out)
    assert np.bincount(f["episode_index"]).tolist() == [50] * 200


def test_mcap_recording_holds_the_same_transitions(push_dataset):
    from kaoffline.data import read_mcap

    episodes, meta, _ = read_mcap(push_dataset / "mcap")
    frames = read_frames(push_dataset)
    for key in episodes[0]:
        np.testing.assert_array_equal(np.concatenate([e[key] for e in episodes]), frames[key], err_msg=key)
    assert meta["env_id"] == "FetchPush-v4" and meta["seed"] == 3


def test_mcap_round_trip_reproduces_every_value(push_dataset, tmp_path):
    ka("convert", push_dataset, tmp_path / "rec.mcap")
    ka("convert", tmp_path / "rec.mcap", tmp_path / "back")
    a, b = read_frames(push_dataset), read_frames(tmp_path / "back")
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    assert load_lerobot(tmp_path / "back").num_episodes == 12
    from mcap.reader import make_reader

    with open(tmp_path / "rec.mcap", "rb") as f:
        topics = {c.topic for c in make_reader(f).get_summary().channels.values()}
    assert {"/kaoffline/transition", "/scene/goal", "/scene/object", "/scene/gripper"} <= topics
