"""`ka eval --video N`: the first N evaluation episodes as MP4 beside eval.json, and the
evaluation the same bytes with and without."""

from pathlib import Path

import numpy as np
from no_gl import no_gl_env

from kaoffline.collect.rollout import episode_seeds
from kaoffline.evaluate import evaluate_policy
from kaoffline.evaluate.run import EVAL_STREAM
from kaoffline.render import close_render_env, open_render_env, read_mp4

POLICY = Path(__file__).resolve().parents[2] / "policies" / "fetchpush-ca1-200ep"


def test_videos_beside_the_same_evaluation(tmp_path):
    plain = evaluate_policy(str(POLICY), "FetchPush-v4", str(tmp_path / "plain"), episodes=2, seed=7)
    filmed = evaluate_policy(
        str(POLICY), "FetchPush-v4", str(tmp_path / "filmed"), episodes=2, seed=7, video=2, video_size=160
    )
    for name in ("eval.json", "episodes.npz"):
        assert (tmp_path / "plain" / name).read_bytes() == (tmp_path / "filmed" / name).read_bytes(), name
    assert "videos" not in plain and filmed["videos"] == [str(tmp_path / "filmed" / f"episode-{i}.mp4") for i in (0, 1)]
    assert sorted(p.name for p in (tmp_path / "filmed").iterdir() if p.suffix == ".mp4") == [
        "episode-0.mp4",
        "episode-1.mp4",
    ]
    # episode 1's first frame is that episode's reset, rendered afresh from its seed
    env = open_render_env("FetchPush-v4", size=160)
    try:
        env.reset(seed=episode_seeds(7 + EVAL_STREAM, 1)[0])
        expected = env.render().astype(int)
    finally:
        close_render_env(env)
    video = read_mp4(tmp_path / "filmed" / "episode-1.mp4")
    assert len(video) == 51 and video.shape[1:] == (200, 160, 3)
    # pixels far off (more than compression moves them): next to none in its own video; the object
    # and goal markers in another episode's
    off = lambda frame: int((np.abs(frame[40:160].astype(int) - expected[40:160]).max(axis=2) > 60).sum())  # noqa: E731
    own, other = off(video[0]), off(read_mp4(tmp_path / "filmed" / "episode-0.mp4")[0])
    assert own * 5 < other and other > 100  # own: a few edge pixels chroma subsampling blurs (17 against 250)


def test_bad_video_requests_are_one_line(tmp_path, capsys):
    from kaoffline.cli.main import main

    out = tmp_path / "ev"
    assert main(["eval", "--policy", str(POLICY), "--env", "FetchPush-v4", "--video", "-1", "--out", str(out)]) == 2
    o, err = capsys.readouterr()
    assert o == "" and err.strip().splitlines() == [
        "ka eval: error: --video -1: expected a number of episodes to record, 0 or more"
    ]


def test_video_without_gl_is_one_line_before_any_episode(tmp_path):
    import subprocess
    import sys

    no_gl = no_gl_env(tmp_path)

    out = tmp_path / "ev"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "kaoffline.cli.main",
            "eval",
            "--policy",
            str(POLICY),
            "--env",
            "FetchPush-v4",
            "--episodes",
            "2",
            "--video",
            "1",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        env=no_gl,
    )
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and r.stdout == "" and len(lines) == 1 and "MUJOCO_GL=egl" in lines[0], r.stderr
    assert not out.exists()
