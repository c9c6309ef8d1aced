"""Shared by the `ka reproduce` tests: a tiny spec, a private Ray temp dir, the command line."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

# FetchReach, 2 methods x 2 seeds, 2 epochs of 2 cycles: a few seconds of training per run
TINY_SPEC = """
[defaults]
her = "final"
distribution_length = 5
offset_length = "auto"
min_nominations = 2
epochs = 2
eval_episodes = 10
cycles = 2
batches = 2
test_episodes = 2
episodes_per_worker = 2
precision = "fp32"

[predictors.tiny]
datasets = [{ policy = "random", episodes = 6, seed = 1 }]
train = { epochs = 1, lr = 1e-3, seed = 0 }

[experiments.reach]
env = "FetchReach-v4"
zone = "all"
workers = 1
methods = ["none", "ca1"]
seeds = [0, 1]
predictor = "tiny"
paper = { none = [90.0, 1.0], ca1 = [95.0, 2.0] }
"""


def write_spec(folder: Path, text: str = TINY_SPEC, name: str = "tiny.toml") -> Path:
    path = Path(folder) / name
    path.write_text(text)
    return path


@pytest.fixture
def tiny_spec(tmp_path) -> Path:
    return write_spec(tmp_path)


def ray_processes(ray_tmp: str) -> list[int]:
    """Pids of the processes of the Ray sessions under `ray_tmp`: Ray renames its processes
    (`ray::...`), so they are found by the files they hold open there, or their command line."""
    pids = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit() or int(proc.name) == os.getpid():
            continue
        try:
            if ray_tmp in (proc / "cmdline").read_bytes().decode(errors="replace"):
                pids.append(int(proc.name))
                continue
            for fd in (proc / "fd").iterdir():
                if os.readlink(fd).startswith(ray_tmp):
                    pids.append(int(proc.name))
                    break
        except OSError:
            continue
    return pids


def kill_ray_processes(ray_tmp: str) -> None:
    for pid in ray_processes(ray_tmp):
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass


@pytest.fixture
def ray_tmp():
    """A short private RAY_TMPDIR (Ray's Unix socket paths must stay under 108 characters); the
    processes of its sessions are ended after the test, by pid."""
    path = tempfile.mkdtemp(prefix="kr", dir="/tmp")
    yield path
    kill_ray_processes(path)
    shutil.rmtree(path, ignore_errors=True)


def ka_env(ray_tmp: str) -> dict:
    return {**os.environ, "RAY_TMPDIR": ray_tmp, "PYTHONUNBUFFERED": "1"}


def ka_reproduce(ray_tmp: str, *args, timeout: float = 400) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "kaoffline.cli.main", "reproduce", *map(str, args)],
        capture_output=True,
        text=True,
        env=ka_env(ray_tmp),
        timeout=timeout,
    )


def start_ka_reproduce(ray_tmp: str, *args) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "kaoffline.cli.main", "reproduce", *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=ka_env(ray_tmp),
    )


def epochs_of(run_dir: Path) -> list[int]:
    path = Path(run_dir) / "progress.csv"
    if not path.exists():
        return []
    return [int(line.split(",")[0]) for line in path.read_text().splitlines()[1:] if line]


def wait_for(cond, timeout: float, what: str, poll: float = 0.1) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(poll)


def one_line_error(r: subprocess.CompletedProcess, *words: str) -> str:
    assert r.returncode != 0, r.stdout + r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.stderr
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


# -- run directories and records written by hand (the trainer's and the evaluator's writers) ----
# x of a goal decides its zone (the arm reaches x ~1.42 at y 0.75): 20 near, 20 far
GOALS = np.array([[1.2, 0.75, 0.42]] * 20 + [[1.6, 0.75, 0.42]] * 20)


def near_far(near: int, far: int) -> np.ndarray:
    """Success on GOALS: the first `near` of the 20 near goals and the first `far` of the 20 far ones."""
    return np.array([True] * near + [False] * (20 - near) + [True] * far + [False] * (20 - far))


def fake_run(
    run,
    epochs_done: int,
    success: np.ndarray | None,
    wall_per_epoch: float = 2.0,
    procs: list[int] | None = None,
    where: str | Path | None = None,
    episodes: bool = True,
    config: dict | None = None,
) -> None:
    """A run directory as the trainer and the evaluator leave it (`procs`: each epoch's rollout
    processes, as progress.csv records them; None: a progress.csv from before that column).
    `where`: another folder (a record); `episodes=False`: no episodes.npz nor evaluated.json (a
    record exported before they were); `config`: settings that differ from the run's."""
    from kaoffline.data.atomic import write_json_atomic
    from kaoffline.evaluate.core import success_summary
    from kaoffline.rl.progress import write_progress

    d = Path(where or run.dir)
    d.mkdir(parents=True)
    write_json_atomic(d / "config.json", {**run.train, "rollout_procs": 2, **(config or {})})
    write_progress(
        d,
        [
            {
                "epoch": e,
                "test_success_rate": e / 10,
                "train_success_rate": 0.0,
                "mean_q": -e / 2,
                "actor_loss": 0.0,
                "critic_loss": 0.0,
                "env_steps": 100 * e,
                "wall_time_s": wall_per_epoch * e,
                "episodes_stored": e,
                "credited_share": 0.0,
                **({"rollout_procs": procs[e - 1]} if procs else {}),
            }
            for e in range(1, epochs_done + 1)
        ],
    )
    if success is None:
        return
    for which, s in (("best", success), ("last", success[::-1] & False)):
        out = d / f"eval-{which}"
        out.mkdir()
        distance = np.where(s, 0.01, 0.3)
        write_json_atomic(
            out / "eval.json", {"env_id": run.env, "zone": run.zone, **success_summary(s, GOALS, distance)}
        )
        if episodes:
            np.savez(out / "episodes.npz", goal=GOALS, success=s, final_distance=distance)
            write_json_atomic(out / "evaluated.json", {"epochs_trained": epochs_done, "checkpoint": which})
