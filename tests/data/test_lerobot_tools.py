"""LeRobot's own dataset tools (lerobot 0.6 `dataset_tools`: merge, split, delete episodes, remove a
feature, recompute stats) accept every kind of dataset kaoffline writes, and each meta file has the
Arrow schema and schema metadata that LeRobot's own writer gives the same features.

The datasets are made by the functions that `ka collect`, `ka train predictor`, `ka annotate`,
`ka train policy --record` and `ka convert` call (the commands are thin wrappers around them), in
this process: a subprocess each would import torch again.
"""

import json
import shutil

import numpy as np
import pyarrow.parquet as pq
import pytest
from conftest import load_lerobot

from kaoffline.data import frames_to_episodes, read_frames, read_info
from kaoffline.data.layout import DEFAULT_FEATURES
from kaoffline.data.schema import FPS, TASK

KINDS = ("collected", "annotated", "recorded", "converted")
DROPPED = "complementary_info.contact"  # the feature remove_feature takes out; every kind has it


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """Two small datasets of each kind: {kind: (a, b)}; a has 2 episodes, b 2 or 3."""
    from kaoffline.annotate import AnnotateConfig, annotate_dataset
    from kaoffline.collect import CollectConfig, collect
    from kaoffline.data import convert
    from kaoffline.predictor.run import train_predictor
    from kaoffline.predictor.train import TrainConfig
    from kaoffline.rl import PolicyTrainConfig, train_policy

    root = tmp_path_factory.mktemp("kinds")
    out = {}
    c = [root / "collected-a", root / "collected-b"]
    for path, episodes, seed in zip(c, (2, 3), (1, 2)):
        collect(
            CollectConfig(env_id="FetchReach-v4", out=str(path), episodes=episodes, policy="random", seed=seed),
            progress=False,
        )
    out["collected"] = tuple(c)
    train_predictor([str(c[0])], str(root / "pred"), TrainConfig(horizon=50, epochs=1))
    out["annotated"] = tuple(root / f"annotated-{x}" for x in "ab")
    for src, dst in zip(c, out["annotated"]):
        annotate_dataset(str(src), str(root / "pred"), str(dst), AnnotateConfig(strategy="ca1"))
    out["recorded"] = tuple(root / f"recorded-{x}" for x in "ab")
    for dst, seed in zip(out["recorded"], (3, 4)):  # 1 worker x 1 cycle x 2 episodes
        train_policy(
            PolicyTrainConfig(
                env_id="FetchReach-v4",
                out=str(root / f"run-{seed}"),
                epochs=1,
                cycles=1,
                batches=1,
                test_episodes=1,
                seed=seed,
                record=str(dst),
            )
        )
    out["converted"] = tuple(root / f"converted-{x}" for x in "ab")
    for src, dst in zip(c, out["converted"]):  # LeRobot -> MCAP -> LeRobot
        convert(src, root / f"{src.name}.mcap")
        convert(root / f"{src.name}.mcap", dst)
    return out


def _keys(root) -> list[str]:
    """The columns an episode is compared on: our features, frame_index and timestamp."""
    return [k for k in read_info(root)["features"] if k not in DEFAULT_FEATURES] + ["frame_index", "timestamp"]


def _episodes(root) -> list[dict]:
    return frames_to_episodes(read_frames(root), _keys(root))


def _assert_holds(root, expected: list[dict]) -> None:
    """kaoffline's reader finds exactly `expected` episodes at `root`, indexed 0..E-1 and 0..N-1."""
    info, frames = read_info(root), read_frames(root)
    keys = list(expected[0])
    assert info["total_episodes"] == len(expected)
    got = frames_to_episodes(frames, keys)
    assert len(got) == len(expected)
    for n, (g, e) in enumerate(zip(got, expected)):
        for k in keys:
            np.testing.assert_array_equal(g[k], e[k], err_msg=f"{root.name} episode {n} {k}")
    lengths = [len(e["frame_index"]) for e in expected]
    np.testing.assert_array_equal(frames["episode_index"], np.repeat(np.arange(len(expected)), lengths))
    np.testing.assert_array_equal(frames["index"], np.arange(sum(lengths)))


def _tasks(root) -> list:
    import pandas as pd

    return pd.read_parquet(root / "meta/tasks.parquet").index.tolist()


# recorded and converted datasets come from the same writer with the collected features: their meta
# files' schemas are checked below in every run, LeRobot's tools on them only with -m slow
@pytest.mark.parametrize(
    "kind", ["collected", "annotated", *(pytest.param(k, marks=pytest.mark.slow) for k in ("recorded", "converted"))]
)
def test_lerobots_dataset_tools_accept_the_dataset(made, kind, tmp_path):
    from lerobot.datasets import dataset_tools as dt

    a, b = made[kind]
    ea, eb = _episodes(a), _episodes(b)
    ds_a, ds_b = load_lerobot(a), load_lerobot(b)
    assert ds_a[0]["task"] == TASK  # a RangeIndex tasks table gave the task index 0 here

    merged = dt.merge_datasets([ds_a, ds_b], "kaoffline/merged", output_dir=tmp_path / "merged")
    assert merged.num_episodes == len(ea) + len(eb) and merged[len(merged) - 1]["task"] == TASK
    _assert_holds(tmp_path / "merged", ea + eb)
    assert _tasks(tmp_path / "merged") == [TASK]

    parts = dt.split_dataset(ds_a, {"first": [0], "rest": list(range(1, len(ea)))}, output_dir=tmp_path / "split")
    assert parts["first"].num_episodes == 1 and parts["rest"][0]["task"] == TASK
    _assert_holds(tmp_path / "split/first", ea[:1])
    _assert_holds(tmp_path / "split/rest", ea[1:])
    assert _tasks(tmp_path / "split/rest") == [TASK]

    kept = dt.delete_episodes(ds_b, [0], output_dir=tmp_path / "deleted", repo_id="kaoffline/deleted")
    assert kept.num_episodes == len(eb) - 1 and kept[0]["task"] == TASK
    _assert_holds(tmp_path / "deleted", eb[1:])
    assert _tasks(tmp_path / "deleted") == [TASK]

    fewer = dt.remove_feature(ds_a, DROPPED, output_dir=tmp_path / "removed", repo_id="kaoffline/removed")
    assert DROPPED not in fewer.meta.features and len(fewer) == sum(len(e["frame_index"]) for e in ea)
    assert DROPPED not in read_info(tmp_path / "removed")["features"] and DROPPED not in read_frames(
        tmp_path / "removed"
    )
    _assert_holds(tmp_path / "removed", [{k: v for k, v in e.items() if k != DROPPED} for e in ea])

    # recompute_stats rewrites stats.json in place from the data: LeRobot's numbers vs the ones we wrote
    shutil.copytree(a, tmp_path / "restat")
    ours = json.loads((tmp_path / "restat/meta/stats.json").read_text())
    dt.recompute_stats(load_lerobot(tmp_path / "restat"))
    theirs = json.loads((tmp_path / "restat/meta/stats.json").read_text())
    assert theirs.keys() == ours.keys()
    for key in [k for k in ours if k not in DEFAULT_FEATURES]:
        _assert_same_stats(ours[key], theirs[key], key, ea)
    _assert_holds(tmp_path / "restat", ea)


def _assert_same_stats(ours: dict, theirs: dict, key: str, episodes: list[dict]) -> None:
    """Our stats of a feature vs LeRobot's `compute_episode_stats` + `aggregate_stats` of the same data.

    LeRobot takes std as sqrt(E[x^2] - E[x]^2) in float32 (we: two passes in float64), so the two
    variances agree to float32 rounding of E[x^2]. Both aggregate quantiles as the count-weighted
    mean of the episodes'; ours are held to numpy's exact linear quantile of each episode, LeRobot's
    (from 5000-bin histograms) to within the widest gap between neighbouring values of an episode."""
    assert theirs.keys() == ours.keys(), key
    o, t = ({s: np.asarray(v, np.float64) for s, v in d.items()} for d in (ours, theirs))
    for s in o:
        assert o[s].shape == t[s].shape, f"{key} {s}"
    for s in ("min", "max", "count"):
        np.testing.assert_array_equal(o[s], t[s], err_msg=f"{key} {s}")
    scale = np.maximum(np.abs(o["min"]), np.abs(o["max"]))
    np.testing.assert_allclose(o["mean"], t["mean"], rtol=0, atol=1e-6 * scale.max(), err_msg=f"{key} mean")
    mean_sq = o["std"] ** 2 + o["mean"] ** 2
    assert (np.abs(o["std"] ** 2 - t["std"] ** 2) <= 1e-6 * mean_sq + 1e-12).all(), f"{key} std {o['std']} {t['std']}"

    values = [np.asarray(e[key], np.float64).reshape(len(e[key]), -1) for e in episodes]
    counts = np.array([len(v) for v in values], np.float64)
    gap = max(float(np.diff(np.sort(v, axis=0), axis=0).max(initial=0.0)) for v in values)
    for name in (s for s in o if s[0] == "q" and s[1:].isdigit()):
        exact = sum(n * np.quantile(v, int(name[1:]) / 100, axis=0) for n, v in zip(counts, values)) / counts.sum()
        np.testing.assert_allclose(o[name].reshape(-1), exact, rtol=1e-6, atol=1e-9, err_msg=f"{key} {name}")
        assert (np.abs(t[name].reshape(-1) - exact) <= gap + 1e-6).all(), (
            f"{key} {name}: LeRobot's {t[name]}, numpy's {exact}"
        )


def _lerobot_written(root, info: dict) -> None:
    """A 2-episode dataset of random values written by LeRobot's own writer, features as in `info`."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = {k: {**v, "shape": tuple(v["shape"])} for k, v in info["features"].items() if k not in DEFAULT_FEATURES}
    rng = np.random.default_rng(0)
    ds = LeRobotDataset.create(
        "lerobot/reference", FPS, features, root=root, robot_type=info["robot_type"], use_videos=False
    )
    for t_len in (3, 4):
        for _ in range(t_len):
            ds.add_frame(
                {
                    "task": TASK,
                    **{
                        k: (
                            rng.random(v["shape"]) > 0.5
                            if v["dtype"] == "bool"
                            else rng.random(v["shape"]).astype(v["dtype"])
                        )
                        for k, v in features.items()
                    },
                }
            )
        ds.save_episode()
    ds.finalize()


def _huggingface(schema) -> dict:
    return json.loads(schema.metadata[b"huggingface"])


@pytest.mark.parametrize("kind", KINDS)
def test_every_meta_file_has_the_schema_lerobots_own_writer_gives(made, kind, tmp_path):
    import pandas as pd

    ours = made[kind][0]
    info = read_info(ours)
    ref = tmp_path / "ref"
    _lerobot_written(ref, info)

    tasks, ref_tasks = pq.read_schema(ours / "meta/tasks.parquet"), pq.read_schema(ref / "meta/tasks.parquet")
    assert b"pandas" in ref_tasks.metadata  # LeRobot writes its tasks table with pandas' to_parquet
    assert tasks.equals(ref_tasks, check_metadata=True), f"{tasks.metadata} != {ref_tasks.metadata}"
    pd.testing.assert_frame_equal(
        pd.read_parquet(ours / "meta/tasks.parquet"), pd.read_parquet(ref / "meta/tasks.parquet")
    )

    ref_episodes = pq.read_schema(ref / "meta/episodes/chunk-000/file-000.parquet")
    files = sorted((ours / "meta/episodes").glob("*/*.parquet"))
    assert files
    for f in files:
        assert pq.read_schema(f).equals(ref_episodes, check_metadata=True), f

    # data: Hugging Face's `datasets` adds a fingerprint of its in-memory table, not part of the format
    ref_data = pq.read_schema(ref / "data/chunk-000/file-000.parquet")
    assert set(ref_data.metadata) == {b"huggingface"} and "fingerprint" in _huggingface(ref_data)
    for f in sorted((ours / "data").glob("*/*.parquet")):
        data = pq.read_schema(f)
        assert data.remove_metadata().equals(ref_data.remove_metadata()), f
        assert set(data.metadata) == set(ref_data.metadata)
        assert _huggingface(data) == {k: v for k, v in _huggingface(ref_data).items() if k != "fingerprint"}

    ref_info = json.loads((ref / "meta/info.json").read_text())
    assert list(info) == list(ref_info)
    counts = ("total_episodes", "total_frames", "splits")
    assert {k: v for k, v in info.items() if k not in counts} == {k: v for k, v in ref_info.items() if k not in counts}
    assert info["splits"] == {"train": f"0:{info['total_episodes']}"}  # LeRobot's save_episode formula
    assert info["total_frames"] == len(read_frames(ours)["index"])

    stats, ref_stats = (json.loads((d / "meta/stats.json").read_text()) for d in (ours, ref))
    assert stats.keys() == ref_stats.keys()
    for key in ref_stats:
        assert {s: np.shape(v) for s, v in stats[key].items()} == {s: np.shape(v) for s, v in ref_stats[key].items()}, (
            key
        )


@pytest.mark.slow
def test_lerobot_edit_dataset_command_merges_two_collected_datasets(made, tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    a, b = made["collected"]
    cmd = Path(sys.executable).parent / "lerobot-edit-dataset"
    r = subprocess.run(
        [
            str(cmd),
            "--new_repo_id",
            "kaoffline/merged",
            "--new_root",
            str(tmp_path / "m"),
            "--operation.type",
            "merge",
            "--operation.repo_ids",
            "['kaoffline/a', 'kaoffline/b']",
            "--operation.roots",
            f"['{a}', '{b}']",
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    _assert_holds(tmp_path / "m", _episodes(a) + _episodes(b))


def test_variable_size_lists_read_like_fixed_ones_and_a_short_one_is_refused(tmp_path):
    """LeRobot's merge writes vectors through pandas as list<float>; one of the wrong length is bad input."""
    import pyarrow as pa
    from conftest import tiny_dataset

    from kaoffline.data import DataError

    tiny_dataset(tmp_path / "d", obs_dim=10)
    path = tmp_path / "d/data/chunk-000/file-000.parquet"
    before = read_frames(tmp_path / "d")
    t = pq.read_table(path)
    i = t.schema.get_field_index("observation.state")
    rows = t["observation.state"].to_pylist()
    pq.write_table(t.set_column(i, "observation.state", pa.array(rows, pa.list_(pa.float32()))), path)
    after = read_frames(tmp_path / "d")
    assert after.keys() == before.keys()
    for k in before:
        np.testing.assert_array_equal(after[k], before[k], err_msg=k)
        assert after[k].dtype == before[k].dtype, k
    rows[7] = rows[7][:9]
    pq.write_table(t.set_column(i, "observation.state", pa.array(rows, pa.list_(pa.float32()))), path)
    with pytest.raises(DataError, match=r"'observation.state' holds lists of lengths \[9, 10\]; expected 10 values"):
        read_frames(tmp_path / "d")
