"""`ka collect --camera front`: camera video in the dataset, the LeRobot way (kaoffline.data.video).

The frames LeRobot's own decoder gives back are held to the pictures the render env draws of the
same states, replayed independently from the recorded simulator state; LeRobot's merge and split
keep them; `ka annotate` keeps the files; without a camera the bytes are as before cameras.

Tolerance. The video is lossy: AV1 (SVT-AV1, LeRobot's default crf 30) of yuv420p, whose colour is
stored at half resolution, so a frame comes back changed by a few levels on average and by more
along the edges of small coloured things (the gripper's, the puck's, the goal's). Measured here at
96 x 96 px: mean |decoded - rendered| about 1-2 levels of 255 per frame. Held to: mean <= 4 levels
per frame, and each decoded frame nearer its own picture than the pictures of the states before
and after it (the frames are the right ones, in order, not only close on average).
"""

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import keep_scheduling, load_lerobot

from kaoffline.data import read_frames, read_info
from kaoffline.data.schema import SIM_STATE_KEY

KEY = "observation.images.front"
SIZE = 96
MEAN_LEVELS = 4.0  # the module docstring


def _collect(out, episodes=5, camera="front", workers=1, seed=3, env_id="FetchPush-v4", flush_every=3):
    from kaoffline.collect import CollectConfig, collect

    cfg = CollectConfig(
        env_id=env_id,
        out=str(out),
        episodes=episodes,
        policy="scripted",
        seed=seed,
        noise_std=0.2,
        flush_every=flush_every,  # 3: two video files, episodes 0-2 and 3-4
        workers=workers,
        camera=camera,
        camera_size=SIZE,
    )
    return collect(cfg, progress=False)


@pytest.fixture(scope="module")
def cam(tmp_path_factory):
    root = tmp_path_factory.mktemp("video") / "push"
    _collect(root)
    return root


def _decoded(root, n_frames: int | None = None) -> np.ndarray:
    """Every frame of observation.images.front as LeRobotDataset decodes it: (N, H, W, 3) uint8."""
    ds = load_lerobot(root)
    n = len(ds) if n_frames is None else n_frames
    return np.stack([(ds[i][KEY].numpy().transpose(1, 2, 0) * 255).round().astype(np.uint8) for i in range(n)])


def _rendered(root) -> np.ndarray:
    """The pictures of states s_0..s_T-1 of every episode, replayed in a render env of its own."""
    from kaoffline.render.scene import close_render_env, open_render_env, replay_pictures

    f = read_frames(root, columns=[SIM_STATE_KEY, "action"])
    env = open_render_env("FetchPush-v4", "all", SIZE)
    try:
        out = []
        for e in np.unique(f["episode_index"]):
            rows = f["episode_index"] == e
            states, actions = f[SIM_STATE_KEY][rows], f["action"][rows]
            out += [p for t, p, _ in replay_pictures(env, states[0], actions) if t < len(actions)]
    finally:
        close_render_env(env)
    return np.stack(out)


def _mean_levels(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs(a.astype(np.int16) - b.astype(np.int16)).reshape(len(a), -1).mean(axis=1)


def test_lerobot_decodes_the_frames_rendered_at_collection(cam):
    decoded, rendered = _decoded(cam), _rendered(cam)
    assert decoded.shape == rendered.shape == (5 * 50, SIZE, SIZE, 3)
    err = _mean_levels(decoded, rendered)
    assert err.max() <= MEAN_LEVELS, f"mean |decoded - rendered| up to {err.max():.2f} levels"
    # each frame is its own state's: nearer its picture than its neighbours' where the scene moved
    for t in range(1, len(decoded) - 1):
        for u in (t - 1, t + 1):
            if _mean_levels(rendered[t : t + 1], rendered[u : u + 1])[0] > 2 * MEAN_LEVELS:
                assert err[t] < _mean_levels(decoded[t : t + 1], rendered[u : u + 1])[0], (t, u)
    assert (rendered[:50].std(axis=0) > 0).any()  # the scene is not one still picture


def test_the_layout_is_lerobots(cam):
    import pyarrow.parquet as pq

    info = read_info(cam)
    spec = info["features"][KEY]
    assert spec["dtype"] == "video" and spec["shape"] == [SIZE, SIZE, 3]
    assert spec["names"] == ["height", "width", "channels"]
    assert {k: spec["info"][k] for k in ("video.codec", "video.pix_fmt", "video.fps", "video.height")} == {
        "video.codec": "av1",
        "video.pix_fmt": "yuv420p",
        "video.fps": 25,
        "video.height": SIZE,
    }
    assert info["video_path"] == "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    files = sorted(p.relative_to(cam).as_posix() for p in (cam / "videos").rglob("*.mp4"))
    assert files == [f"videos/{KEY}/chunk-000/file-000.mp4", f"videos/{KEY}/chunk-000/file-001.mp4"]
    ep = pq.read_table(cam / "meta/episodes/chunk-000/file-000.parquet").to_pydict()
    assert ep[f"videos/{KEY}/from_timestamp"] == [0.0, 2.0, 4.0]  # 50 frames at 25 fps each, one after another
    assert ep[f"videos/{KEY}/to_timestamp"] == [2.0, 4.0, 6.0]
    mean = np.array(ep[f"stats/{KEY}/mean"])
    assert mean.shape == (3, 3, 1, 1) and (0 < mean).all() and (mean < 1).all()
    assert "observation.images.front" not in pq.read_schema(cam / "data/chunk-000/file-000.parquet").names
    stats = json.loads((cam / "meta/stats.json").read_text())[KEY]
    assert np.shape(stats["mean"]) == (3, 1, 1) and stats["count"] == [5 * 50 * SIZE * SIZE]  # pixels
    assert json.loads((cam / "meta/kaoffline.json").read_text())["camera"]["feature"] == KEY


def _lerobot_video_reference(root) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = {
        "observation.state": {"dtype": "float32", "shape": (3,), "names": None},
        KEY: {"dtype": "video", "shape": (32, 32, 3), "names": ["height", "width", "channels"]},
    }
    ds = LeRobotDataset.create("lerobot/ref", 25, features, root=root, use_videos=True, video_backend="pyav")
    rng = np.random.default_rng(0)
    # LeRobot's writer opens SVT-AV1 on this thread, which (as root) makes it real-time for good
    with keep_scheduling():
        for _ in range(2):
            for _ in range(4):
                ds.add_frame(
                    {
                        "task": "t",
                        "observation.state": rng.random(3).astype(np.float32),
                        KEY: (rng.random((32, 32, 3)) * 255).astype(np.uint8),
                    }
                )
            ds.save_episode()
        ds.finalize()


def test_the_episode_index_and_info_are_as_lerobots_own_writer_gives_them(cam, tmp_path):
    import pyarrow.parquet as pq

    ref = tmp_path / "ref"
    _lerobot_video_reference(ref)
    theirs, ours = (pq.read_schema(r / "meta/episodes/chunk-000/file-000.parquet") for r in (ref, cam))
    video_cols = [n for n in theirs.names if KEY in n]
    assert video_cols == [n for n in ours.names if KEY in n]
    for n in video_cols:
        assert theirs.field(n).type == ours.field(n).type, n
    # the video columns right after the data ones, as LeRobot's
    assert ours.names.index(f"videos/{KEY}/chunk_index") == ours.names.index("dataset_to_index") + 1
    ref_spec, spec = (read_info(r)["features"][KEY] for r in (ref, cam))
    assert list(spec) == list(ref_spec) and spec["info"].keys() == ref_spec["info"].keys()
    assert {k: v for k, v in spec["info"].items() if k not in ("video.height", "video.width")} == {
        k: v for k, v in ref_spec["info"].items() if k not in ("video.height", "video.width")
    }


def test_workers_and_reruns_give_the_same_bytes_and_the_camera_leaves_the_data_as_it_was(cam, tmp_path):
    one, two = tmp_path / "a/push", tmp_path / "b/push"
    _collect(one)
    _collect(two, workers=2)
    plain = tmp_path / "c/push"
    _collect(plain, camera=None)
    files = sorted(p.relative_to(cam) for p in cam.rglob("*") if p.is_file())
    assert len([f for f in files if f.suffix == ".mp4"]) == 2
    for f in files:
        assert (one / f).read_bytes() == (cam / f).read_bytes() == (two / f).read_bytes(), f
    for f in sorted((plain / "data").rglob("*.parquet")):  # rendering moved nothing in the simulator
        assert f.read_bytes() == (cam / f.relative_to(plain)).read_bytes(), f


# sha256 of a collection made at the commit before cameras (d9babf7), as _collect(camera=None, episodes=6,
# flush_every=4) makes it:
# the files a camera could have changed. info.json is compared less the provenance block the writer
# since carries on observation.state (kaoffline.data.provenance, written without a camera as with one).
BEFORE = {
    "data/chunk-000/file-000.parquet": "a57d8139cc8d453c8dc966ff5d18da538bf8c3522a15a207e1a354ddf621a56f",
    "data/chunk-000/file-001.parquet": "8bd1eb15a75dc81fc8e19a6840874165dc19444738d151070f45508e31588e0d",
    "meta/episodes/chunk-000/file-000.parquet": "11228ef4d7102ba3ee567dd30c5a4a57a7fa56fddddc9adb364db647b6858088",
    "meta/episodes/chunk-000/file-001.parquet": "fb736e53d9be943bc3a08f95e9a424487b1cc147e6cfe0283575e11d8e85b1f0",
    "meta/stats.json": "f950a8f805439bdadbdebccce867290c6992f66f8542ecf3715d95263fc7fc29",
    "meta/tasks.parquet": "92f9392d87b4b075ce2731a32ec26f1ac345257beb0ab05fa17e99e2977987d7",
    "meta/info.json": "6839f10d8c3c4cb2f07e95e4e618f8a84148530f1de64f994863304eaaff0fbb",
}


def test_without_a_camera_the_bytes_are_as_before_cameras(tmp_path):
    out = tmp_path / "push"
    _collect(out, episodes=6, camera=None, flush_every=4)
    assert not (out / "videos").exists()
    info = json.loads((out / "meta/info.json").read_text())
    info["features"]["observation.state"].pop("info", None)
    got = {f: hashlib.sha256((out / f).read_bytes()).hexdigest() for f in BEFORE if f != "meta/info.json"}
    got["meta/info.json"] = hashlib.sha256((json.dumps(info, indent=2) + "\n").encode()).hexdigest()
    assert got == BEFORE


def test_lerobots_merge_and_split_keep_the_videos(cam, tmp_path):
    from lerobot.datasets import dataset_tools as dt

    other = tmp_path / "other"
    _collect(other, episodes=2, seed=4)
    src, src_other = _decoded(cam), _decoded(other)

    dt.merge_datasets([load_lerobot(cam), load_lerobot(other)], "kaoffline/merged", output_dir=tmp_path / "merged")
    merged = _decoded(tmp_path / "merged")
    np.testing.assert_array_equal(merged, np.concatenate([src, src_other]))  # packets copied: bit for bit

    # whole video files kept: copied, bit for bit; a file cut in two: LeRobot re-encodes the kept part
    dt.split_dataset(load_lerobot(cam), {"first": [0, 1, 2], "rest": [3, 4]}, output_dir=tmp_path / "split")
    np.testing.assert_array_equal(_decoded(tmp_path / "split/first"), src[:150])
    np.testing.assert_array_equal(_decoded(tmp_path / "split/rest"), src[150:])
    with keep_scheduling():  # the re-encoding opens SVT-AV1 on this thread (see `_scheduling_kept`)
        dt.split_dataset(load_lerobot(cam), {"one": [1], "others": [0, 2, 3, 4]}, output_dir=tmp_path / "cut")
    one = _decoded(tmp_path / "cut/one")
    assert one.shape == (50, SIZE, SIZE, 3)
    assert _mean_levels(one, src[50:100]).max() <= MEAN_LEVELS  # a second generation of the same lossy code


def test_annotate_keeps_the_video(cam, tmp_path):
    from kaoffline.annotate import AnnotateConfig, annotate_dataset
    from kaoffline.predictor.run import train_predictor
    from kaoffline.predictor.train import TrainConfig

    train_predictor([str(cam)], str(tmp_path / "pred"), TrainConfig(horizon=50, epochs=1))
    out = tmp_path / "ann"
    annotate_dataset(str(cam), str(tmp_path / "pred"), str(out), AnnotateConfig(strategy="ca1"))
    assert read_info(out)["features"][KEY] == read_info(cam)["features"][KEY]
    np.testing.assert_array_equal(_decoded(out), _decoded(cam))
    ours, source = (json.loads((d / "meta/stats.json").read_text())[KEY] for d in (out, cam))
    assert ours.keys() == source.keys()
    for s in ours:  # the same per-episode stats, aggregated in one batch here and in two there
        np.testing.assert_allclose(ours[s], source[s], rtol=1e-12, err_msg=s)


@pytest.mark.slow  # about 50 s: the viewer's own process imports torch and rerun
def test_lerobots_viewer_saves_a_recording_of_the_dataset(cam, tmp_path):
    """`lerobot-dataset-viz --save 1` (no display): it needs rerun-sdk (LeRobot's `viz` extra)."""
    pytest.importorskip("rerun", reason="rerun-sdk (LeRobot's viz extra) is not installed")
    viz = [sys.executable, "-m", "lerobot.scripts.lerobot_dataset_viz"]
    args = ["--repo-id", "kaoffline/push", "--root", str(cam), "--episode-index", "1", "--save", "1"]
    r = subprocess.run([*viz, *args, "--output-dir", str(tmp_path), "--num-workers", "0"], capture_output=True)
    assert r.returncode == 0, r.stderr.decode()[-2000:]
    rrd = tmp_path / "kaoffline_push_episode_1.rrd"
    assert rrd.stat().st_size > 50 * 1000  # 50 frames of video logged (the episode's numbers alone are a few kB)


def test_bad_camera_requests_are_one_line(tmp_path, cam):
    from kaoffline.collect import CollectConfig, CollectError, collect
    from kaoffline.collect.sinks import OutputError

    base = dict(env_id="FetchPush-v4", out=str(tmp_path / "x"), episodes=1, camera="front")
    for extra, match in (
        ({"camera": "top"}, r"^--camera top: expected one of front$"),
        ({"camera_size": 95}, r"^--camera-size 95: expected an even number"),
        ({"format": "mcap"}, r"^--camera front: video goes into the LeRobot dataset"),
    ):
        with pytest.raises(CollectError, match=match):
            collect(CollectConfig(**{**base, **extra}), progress=False)
    # continuing a dataset with video without the camera (or the other way) mixes two kinds: refused
    with pytest.raises(OutputError, match=r"holds a dataset with camera=\{.*this run has camera=null"):
        _collect(cam, episodes=6, camera=None)


def test_no_gl_backend_is_one_line_before_any_progress(tmp_path):
    sys.path.insert(0, str(Path(__file__).parents[1] / "render"))
    from no_gl import no_gl_env

    env = no_gl_env(tmp_path)
    r = subprocess.run(
        [
            str(Path(sys.executable).parent / "ka"),
            "collect",
            "--env",
            "FetchPush-v4",
            "--episodes",
            "2",
            "--camera",
            "front",
            "--out",
            str(tmp_path / "d"),
        ],
        env=env,
        capture_output=True,
        text=True,
    )
    assert r.returncode != 0
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "MUJOCO_GL=egl" in lines[0] and "libegl-mesa0" in lines[0]
    assert not (tmp_path / "d").exists() and "collect" not in r.stdout


def test_encoding_leaves_the_scheduling_of_this_process_as_it_was():
    # SVT-AV1 makes the thread that opens it SCHED_FIFO 99 when it may (root): our encoding opens it
    # on LeRobot's encoder thread, which ends with the episode, so neither this thread nor one
    # started after it runs real-time (what a camera collection beside a training run needs)
    import threading

    from kaoffline.data.video import encode_episode

    before = os.sched_getscheduler(0)
    clip = encode_episode(np.zeros((6, 32, 32, 3), np.uint8), 25)
    assert clip.data[4:8] == b"ftyp"  # an MP4 came out
    seen = []
    t = threading.Thread(target=lambda: seen.append(os.sched_getscheduler(0)))
    t.start()
    t.join()
    assert os.sched_getscheduler(0) == before and seen == [before]
