"""`ka render` end to end on the committed annotated FetchSlide sample (it records the simulator
state): the replay is the recording, the video shows the strike, the flags are on the marked
frames, and bad input is one line with nothing written."""

import os
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest
from conftest import tiny_dataset
from no_gl import no_gl_env
from PIL import Image

from kaoffline.cli.main import main
from kaoffline.data import read_frames
from kaoffline.data.episodes import episodes_array
from kaoffline.data.schema import SIM_STATE_KEY
from kaoffline.render import (
    MARKS,
    RenderConfig,
    close_render_env,
    open_render_env,
    read_mp4,
    render_dataset,
    replay_pictures,
)

SAMPLE = Path(__file__).resolve().parents[2] / "datasets/sample-slide-ca1"
EPISODE = 12  # a successful strike: key action 18, decisive step 16, last contact 17 (ka annotate --decisive)


@pytest.fixture(scope="module")
def recorded():
    return episodes_array(read_frames(SAMPLE), str(SAMPLE))


@pytest.fixture(scope="module")
def env():
    e = open_render_env("FetchSlide-v4", size=256)
    yield e
    close_render_env(e)


def test_the_replay_is_the_recording(recorded, env):
    states, achieved = [], []
    for _, picture, obs in replay_pictures(env, recorded[SIM_STATE_KEY][EPISODE, 0], recorded["action"][EPISODE]):
        assert picture.shape == (256, 256, 3)
        states.append(obs["observation"]), achieved.append(obs["achieved_goal"])
    np.testing.assert_array_equal(np.float32(states[:-1]), recorded["observation.state"][EPISODE])
    np.testing.assert_array_equal(np.float32(states[1:]), recorded["next.observation.state"][EPISODE])
    np.testing.assert_array_equal(np.float32(achieved[-1]), recorded["next.observation.achieved_goal"][EPISODE, -1])


def _segmentation(env) -> np.ndarray:
    """(H, W) MuJoCo object id of the geom seen at each pixel (-1: none), from the render env's
    own viewer and camera (gymnasium's segmentation overflows uint8 on numpy 2)."""
    v = env.sim.mujoco_renderer.viewer
    v.make_context_current()
    mujoco.mjv_updateScene(env.model, env.data, v.vopt, v.pert, v.cam, mujoco.mjtCatBit.mjCAT_ALL, v.scn)
    v.scn.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = v.scn.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 1
    try:
        mujoco.mjr_render(v.viewport, v.scn, v.con)
        rgb = np.zeros((v.viewport.height, v.viewport.width, 3), np.uint8)
        mujoco.mjr_readPixels(rgb, None, v.viewport, v.con)
    finally:
        v.scn.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = v.scn.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 0
    seg = rgb[::-1].astype(np.int64) @ np.array([1, 1 << 8, 1 << 16]) - 1  # the seen geom's segid per pixel
    ids = np.full(v.scn.ngeom + 1, -1)
    for i in range(v.scn.ngeom):
        g = v.scn.geoms[i]
        if g.objtype == mujoco.mjtObj.mjOBJ_GEOM and 0 <= g.segid < v.scn.ngeom:
            ids[g.segid] = g.objid
    return ids[np.where((seg >= 0) & (seg < v.scn.ngeom), seg, -1)]


def _puck_pixels(env, state, actions, steps):
    """Where the puck is in the picture at each of `steps`, from MuJoCo's segmentation."""
    return {t: _segmentation(env) == env._obj_geom for t, _, _ in replay_pictures(env, state, actions) if t in steps}


def test_the_video_shows_the_puck_leave_on_the_strike(recorded, env, tmp_path):
    r = render_dataset(SAMPLE, tmp_path / "out", RenderConfig(episodes=str(EPISODE), size=256, hold=1))
    video = read_mp4(r["files"][0])
    assert video.shape == (51, 256 + 64, 256, 3)  # one frame per state with hold 1; the strip under each
    contact = np.flatnonzero(recorded["complementary_info.contact"][EPISODE, :, 0])
    first, last = int(contact[-1]) - 1, 50  # the strike: from the state before the last contact to the end
    masks = _puck_pixels(env, recorded[SIM_STATE_KEY][EPISODE, 0], recorded["action"][EPISODE], {first, last})
    assert masks[first].sum() > 15 and masks[last].sum() > 15
    (y0, x0), (y1, x1) = (np.argwhere(masks[t]).mean(axis=0) for t in (first, last))
    travel = (
        recorded["next.observation.achieved_goal"][EPISODE, -1] - recorded["observation.achieved_goal"][EPISODE, first]
    )
    assert travel[0] > 0.15 and x1 - x0 > 20  # +x is to the right in the picture
    # in the video's own pixels: dark puck where segmentation says, table where it has gone
    gray = lambda t: video[t, :256].astype(int).sum(axis=2)  # noqa: E731
    only_first = masks[first] & ~masks[last]
    assert gray(first)[only_first].mean() < 350 < 500 < gray(last)[only_first].mean()
    assert gray(last)[masks[last]].mean() < 350 < 500 < gray(first)[masks[last] & ~masks[first]].mean()


def test_flags_are_on_the_marked_frames_and_held(tmp_path):
    out = tmp_path / "out"
    r = render_dataset(SAMPLE, out, RenderConfig(episodes=f"{EPISODE},9", size=128, hold=3, gif=True))
    steps = r["marks"][EPISODE]
    assert steps == {"key action": 18, "decisive step": 16, "last contact": 17}
    assert sorted(os.listdir(out)) == ["episode-12.gif", "episode-12.mp4", "episode-9.gif", "episode-9.mp4"]
    video, start = read_mp4(out / "episode-12.mp4", times=True)
    assert len(video) == 51  # a frame per state: a held one is encoded once, shown 3 frame intervals
    shown = np.diff(np.append(start, 51 / 25 + 3 * 2 / 25))
    np.testing.assert_allclose(shown, [0.12 if t in steps.values() else 0.04 for t in range(51)], atol=1e-6)
    border = slice(128 - 3, 128)  # the picture's bottom border (4 px at this size; 3 clear of the chroma edge)
    for name, t in steps.items():
        colour = video[t, border, 10:118].reshape(-1, 3).mean(axis=0)
        assert np.abs(colour - MARKS[name]).max() < 40, (name, colour)
        for n in (t - 1, t + 1):
            if n not in steps.values():
                other = video[n, border, 10:118].reshape(-1, 3).mean(axis=0)
                assert np.abs(other - MARKS[name]).max() > 60, (name, n)
    assert steps["decisive step"] - 1 not in steps.values()  # one unflagged neighbour at least is checked
    gif = Image.open(out / "episode-12.gif")
    assert gif.n_frames == 51
    gif.seek(17)
    assert gif.info["duration"] == 120
    gif.seek(19)
    assert gif.info["duration"] == 40
    gif.seek(18)
    assert gif.info["duration"] == 120
    key = np.asarray(gif.convert("RGB"))[border, 10:118].reshape(-1, 3).mean(axis=0)
    assert np.abs(key - MARKS["key action"]).max() < 30
    gif.seek(15)
    before = np.asarray(gif.convert("RGB"))[border, 10:118].reshape(-1, 3).mean(axis=0)
    assert np.abs(before - MARKS["decisive step"]).max() > 60


def test_the_command_line(capsys, tmp_path):
    code = main(
        ["render", str(SAMPLE), "--episodes", "9", "--size", "96", "--out", str(tmp_path / "v"), "--no-progress"]
    )
    out = capsys.readouterr().out
    assert code == 0 and "episode 9: key action t=12, decisive step t=11, last contact t=12" in out
    video, start = read_mp4(tmp_path / "v/episode-9.mp4", times=True)
    assert len(video) == 51 and np.diff(start)[11:13].round(2).tolist() == [0.48, 0.48]  # t = 11, 12 held 12 frames
    assert not [p for p in os.listdir(tmp_path / "v") if p.startswith(".")]  # no temporary left


def _refused(capsys, argv, out, *words):
    try:
        code = main([str(a) for a in argv])
    except SystemExit as e:
        code = e.code
    o, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert code == 2 and o == "" and len(lines) == 1 and "Traceback" not in err, err
    for w in words:
        assert w in lines[0], lines[0]
    assert not out.exists()


def test_a_dataset_without_the_simulator_state(capsys, tmp_path):
    tiny_dataset(tmp_path / "ds")
    _refused(
        capsys,
        ["render", tmp_path / "ds", "--out", tmp_path / "out"],
        tmp_path / "out",
        "complementary_info.initial_sim_state",
        "ka collect --env FetchPush-v4",
    )


@pytest.mark.parametrize(
    "extra, words",
    [
        (["--episodes", "3,20,99"], ["--episodes 20,99", "0..19"]),
        (["--episodes", "1-3"], ["--episodes 1-3", "separated by commas"]),
        (["--size", "99"], ["--size 99", "even"]),
        (["--size", "8"], ["--size 8", "from 64 to 2048"]),
        (["--variant", "both"], ["--variant both", "orig, final"]),
    ],
)
def test_bad_settings(capsys, tmp_path, extra, words):
    _refused(capsys, ["render", SAMPLE, "--out", tmp_path / "out", *extra], tmp_path / "out", *words)


def test_no_gl_backend_is_one_line(tmp_path):
    no_gl = no_gl_env(tmp_path)
    # the machine without GL: MUJOCO_GL and the packages that provide it named
    r = subprocess.run(
        [sys.executable, "-m", "kaoffline.cli.main", "render", str(SAMPLE), "--out", str(tmp_path / "out")],
        capture_output=True,
        text=True,
        env=no_gl,
    )
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and r.stdout == "", r.stderr
    assert "MUJOCO_GL=egl" in lines[0] and "libegl-mesa0" in lines[0] and "libosmesa6" in lines[0]
    assert not (tmp_path / "out").exists()


def test_the_filmstrip_flags_the_marked_pictures_only(recorded):
    from kaoffline.render import filmstrip

    marks, pictures = filmstrip(SAMPLE, EPISODE, size=96)
    assert [t for t, _ in pictures] == [15, 16, 17, 18, 19]  # each mark and one step either side
    b = slice(96 - 4, 96)
    for t, picture in pictures:
        edge = picture[b].reshape(-1, 3)
        names = marks.at(t)
        assert (edge == MARKS[names[0]]).all() if names else not any((edge == c).all() for c in MARKS.values()), t


def test_a_recording_the_replay_does_not_reproduce_is_refused_before_writing(capsys, tmp_path):
    import shutil

    import pyarrow as pa
    import pyarrow.parquet as pq

    copy = tmp_path / "ds"
    shutil.copytree(SAMPLE, copy)
    path = copy / "data/chunk-000/file-000.parquet"
    table = pq.read_table(path)
    state = np.array(table.column("observation.state").combine_chunks().flatten()).reshape(table.num_rows, -1)
    state[EPISODE * 50 + 30, 3] += 1e-3  # the object's x at step 30, a millimetre off what the physics gives
    column = pa.FixedSizeListArray.from_arrays(pa.array(state.ravel(), pa.float32()), state.shape[1])
    pq.write_table(
        table.set_column(table.schema.get_field_index("observation.state"), "observation.state", column), path
    )
    _refused(
        capsys,
        ["render", copy, "--episodes", f"0,{EPISODE}", "--out", tmp_path / "out"],
        tmp_path / "out",
        f"episode {EPISODE} replays differently from step 30",
    )


def test_an_out_that_is_a_file(capsys, tmp_path):
    (tmp_path / "out").write_text("x")
    code = main(["render", str(SAMPLE), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2 and err.strip().splitlines() == [
        f"ka render: error: --out {tmp_path / 'out'}: exists and is not a folder"
    ]
    assert (tmp_path / "out").read_text() == "x"
