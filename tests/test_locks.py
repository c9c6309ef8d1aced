"""Writers hold a lock (kaoffline.locks): a second writer of a folder is refused at once, naming
the holder; kill -9 of the holder leaves the lock free; the lock file lives beside the target and
is gone once the writer is done."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from conftest import ka, tree_bytes

from kaoffline import locks
from kaoffline.data.schema import DataError
from kaoffline.locks import WriterBusy, lock_path, writer_lock

ENV = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl"}
# a process that takes the writer locks of its arguments, says so, and sleeps holding them
HOLDER = """
import contextlib, sys, time
from kaoffline.locks import writer_lock
with contextlib.ExitStack() as s:
    for t in sys.argv[1:]:
        s.enter_context(writer_lock(t))
    print("held", flush=True)
    time.sleep(float(__import__("os").environ.get("HOLD_S", "600")))
"""


def hold(*targets, hold_s: float = 600) -> subprocess.Popen:
    p = subprocess.Popen(
        [sys.executable, "-c", HOLDER, *map(str, targets)],
        stdout=subprocess.PIPE,
        text=True,
        env={**ENV, "HOLD_S": str(hold_s)},
    )
    assert p.stdout.readline().strip() == "held"
    return p


def kill9(p: subprocess.Popen) -> None:
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    assert p.returncode == -signal.SIGKILL


def one_line(r) -> str:
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    return lines[0]


# -- the lock module ------------------------------------------------------------------------------
def test_lock_file_is_beside_records_the_holder_and_is_removed_after(tmp_path):
    target = tmp_path / "d"
    before = time.time()
    with writer_lock(target) as path:
        assert path == tmp_path / ".d.lock"
        rec = json.loads(path.read_text())
        assert rec["pid"] == os.getpid()
        assert rec["command"] == locks.command_line()
        started = time.mktime(time.strptime(rec["started"], "%Y-%m-%d %H:%M:%S"))
        assert before - 1 <= started <= time.time() + 1
        assert not target.exists()  # the lock never makes the target
    assert sorted(os.listdir(tmp_path)) == []


def test_another_process_is_refused_at_once_naming_the_holder_and_kill_9_frees_it(tmp_path):
    target = tmp_path / "d"
    holder = hold(target)
    try:
        t0 = time.monotonic()
        with pytest.raises(WriterBusy) as e:
            with writer_lock(target, flag="--out"):
                pass
        assert time.monotonic() - t0 < 1.0
        msg = str(e.value)
        assert msg.startswith(f"{target} is being written by pid {holder.pid} (")
        assert " started at " in msg and msg.endswith("; wait for it or choose another --out")
        assert "\n" not in msg
    finally:
        kill9(holder)
    assert (tmp_path / ".d.lock").exists()  # a killed holder leaves its file, but not its lock
    with writer_lock(target) as path:
        assert json.loads(path.read_text())["pid"] == os.getpid()
    assert not path.exists()


def test_reentrant_in_the_holding_thread_refused_in_another(tmp_path):
    target = tmp_path / "d"
    errors = []

    def other():
        try:
            with writer_lock(target):
                errors.append(None)
        except WriterBusy as e:
            errors.append(str(e))

    with writer_lock(target) as path:
        with writer_lock(target):
            pass
        assert path.exists()  # the outer hold goes on
        t = threading.Thread(target=other)
        t.start()
        t.join()
    assert errors[0] is not None and f"pid {os.getpid()} (" in errors[0]
    t = threading.Thread(target=other)
    t.start()
    t.join()
    assert errors[1] is None


def test_wait_s_waits_for_a_holder_that_finishes(tmp_path):
    target = tmp_path / "d"
    # the holder's sleep starts after `before` (it is measured before the holder exists), so it lets
    # go no sooner than before + 3 s; timing from after hold() returns would race the holder's clock
    before = time.monotonic()
    holder = hold(target, hold_s=3)
    t0 = time.monotonic()
    with pytest.raises(WriterBusy):
        with writer_lock(target, wait_s=0.3):
            pass
    assert 0.3 <= time.monotonic() - t0 < 2.0  # gave up after wait_s, not when the holder let go
    with writer_lock(target, wait_s=30) as path:
        assert time.monotonic() - before >= 3  # not before the holder let go
        assert json.loads(path.read_text())["pid"] == os.getpid()
    assert holder.wait(timeout=30) == 0


# a counter file read, bumped and rewritten by two processes with a pause between read and write:
# only mutual exclusion, through every take-over of a just-removed lock file, keeps every bump
BUMPER = """
import sys, time
from pathlib import Path
from kaoffline.locks import writer_lock
target, counter = Path(sys.argv[1]), Path(sys.argv[2])
for _ in range(int(sys.argv[3])):
    with writer_lock(target, wait_s=60):
        n = int(counter.read_text())
        time.sleep(0.002)
        counter.write_text(str(n + 1))
"""


def test_two_processes_taking_turns_never_overlap(tmp_path):
    counter = tmp_path / "counter"
    counter.write_text("0")
    procs = [
        subprocess.Popen([sys.executable, "-c", BUMPER, str(tmp_path / "d"), str(counter), "60"], env=ENV)
        for _ in range(2)
    ]
    assert [p.wait(timeout=120) for p in procs] == [0, 0]
    assert counter.read_text() == "120"
    assert not (tmp_path / ".d.lock").exists()


def test_two_spellings_of_a_folder_share_its_lock(tmp_path):
    (tmp_path / "real").mkdir()
    (tmp_path / "alias").symlink_to(tmp_path / "real")
    assert lock_path(tmp_path / "alias") == lock_path(tmp_path / "real") == tmp_path / ".real.lock"
    assert lock_path(tmp_path / "x" / ".." / "real") == tmp_path / ".real.lock"


def test_a_file_in_the_way_is_one_line_and_writes_nothing(tmp_path):
    (tmp_path / "a-file").write_text("x")
    with pytest.raises(DataError, match="a-file is a file"):
        with writer_lock(tmp_path / "a-file" / "sub" / "out"):
            pass
    assert sorted(os.listdir(tmp_path)) == ["a-file"]


def test_the_reproduce_run_lock_is_the_run_directorys_writer_lock(tmp_path):
    from kaoffline.reproduce.runs import RunLocked, held_lock
    from kaoffline.reproduce.runs import lock_path as run_lock_path

    class Run:
        dir = str(tmp_path / "exp" / "none-s0")

    path = run_lock_path(Run())
    assert path == tmp_path / "exp" / ".none-s0.lock"
    with held_lock(path, wait_s=0):
        with writer_lock(Run.dir):  # train_policy inside the trial re-enters it
            pass
        holder = subprocess.run(
            [sys.executable, "-c", HOLDER, Run.dir], capture_output=True, text=True, env=ENV, timeout=60
        )
        assert holder.returncode == 1 and f"is being written by pid {os.getpid()} (" in holder.stderr
    holder = hold(Run.dir)
    try:
        with pytest.raises(RunLocked, match=f"the run is held by pid {holder.pid} "):
            with held_lock(path, wait_s=0):
                pass
    finally:
        kill9(holder)


# -- the commands ---------------------------------------------------------------------------------
def collect_args(out, seed):
    return [
        "collect",
        "--env",
        "FetchReach-v4",
        "--episodes",
        "4",
        "--workers",
        "1",
        "--seed",
        seed,
        "--out",
        out,
        "--no-progress",
    ]


def test_two_collectors_started_together_one_is_refused_the_other_writes_a_lone_runs_bytes(tmp_path):
    out = tmp_path / "race" / "d"
    procs = {
        seed: subprocess.Popen(
            [sys.executable, "-m", "kaoffline.cli.main", *map(str, collect_args(out, seed))],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=ENV,
        )
        for seed in (4, 5)
    }
    results = {seed: (p.wait(timeout=300), *p.communicate()) for seed, p in procs.items()}
    assert sorted(rc for rc, _, _ in results.values()) == [0, 2], results
    winner = next(s for s, (rc, _, _) in results.items() if rc == 0)
    loser = 9 - winner
    lines = results[loser][2].strip().splitlines()
    assert len(lines) == 1, results[loser][2]
    # started together, the loser meets the winner's lock; started a moment late (a loaded machine),
    # it meets the winner's finished dataset instead: refused either way, nothing mixed
    held = lines[0].startswith(
        f"ka collect: error: {out} is being written by pid {procs[winner].pid} "
        f"(ka collect --env FetchReach-v4 --episodes 4 --workers 1 --seed {winner} "
    ) and lines[0].endswith("; wait for it or choose another --out")
    finished = lines[0] == (
        f"ka collect: error: {out}: holds a dataset with seed={winner}, this run has seed={loser}; "
        f"refusing to mix them (choose another --out)"
    )
    assert held or finished, lines[0]
    assert json.loads((out / "meta/kaoffline.json").read_text())["seed"] == winner
    ka(*collect_args(tmp_path / "lone" / "d", winner))
    assert tree_bytes(out) == tree_bytes(tmp_path / "lone" / "d")
    assert sorted(os.listdir(tmp_path / "race")) == ["d"]  # no lock file left


SPEC = """
[defaults]
her = "future"
distribution_length = 5
offset_length = "auto"
min_nominations = 2
epochs = 1
eval_episodes = 2
cycles = 1
batches = 1
test_episodes = 1
episodes_per_worker = 1
precision = "fp32"

[experiments.reach]
env = "FetchReach-v4"
zone = "all"
workers = 1
methods = ["none"]
seeds = [0]
paper = { none = [90.0, 1.0] }
"""


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """A dataset, a predictor and a trained policy: every writer's inputs, valid."""
    from kaoffline.collect import CollectConfig, collect
    from kaoffline.predictor.run import train_predictor
    from kaoffline.predictor.train import TrainConfig
    from kaoffline.rl import PolicyTrainConfig, train_policy

    root = tmp_path_factory.mktemp("inputs")
    collect(CollectConfig(env_id="FetchReach-v4", out=str(root / "data"), episodes=6, seed=1), progress=False)
    train_predictor([str(root / "data")], str(root / "pred"), TrainConfig(epochs=1, horizon=10))
    train_policy(
        PolicyTrainConfig(
            env_id="FetchReach-v4", out=str(root / "run"), epochs=1, cycles=1, batches=1, test_episodes=1, seed=0
        )
    )
    (root / "spec.toml").write_text(SPEC)
    return root


def commands(i: Path, out: Path) -> dict[str, tuple[list, Path, str, list[Path]]]:
    """name -> (arguments, the target held, its flag, what must not be written)."""
    run = [
        "train",
        "policy",
        "--env",
        "FetchReach-v4",
        "--epochs",
        "1",
        "--cycles",
        "1",
        "--batches",
        "1",
        "--test-episodes",
        "1",
        "--no-progress",
    ]
    return {
        "collect": (collect_args(out / "collect", 4), out / "collect", "--out", []),
        "annotate": (
            [
                "annotate",
                "--dataset",
                i / "data",
                "--predictor",
                i / "pred",
                "--strategy",
                "ca1",
                "--out",
                out / "annotate",
            ],
            out / "annotate",
            "--out",
            [out / ".annotate.annotating"],
        ),
        "convert": (["convert", i / "data", out / "convert.mcap"], out / "convert.mcap", "DST", []),
        "train policy": ([*run, "--out", out / "train"], out / "train", "--out", []),
        "train policy --record": (
            [*run, "--out", out / "train-rec", "--record", out / "record"],
            out / "record",
            "--record",
            [out / "train-rec"],
        ),
        "eval": (
            [
                "eval",
                "--policy",
                i / "run",
                "--env",
                "FetchReach-v4",
                "--episodes",
                "2",
                "--out",
                out / "eval",
                "--no-progress",
            ],
            out / "eval",
            "--out",
            [],
        ),
        "reproduce": (
            ["reproduce", i / "spec.toml", "--out", out / "grid", "--no-progress"],
            out / "grid",
            "--out",
            [],
        ),
    }


def run_all(argvs: dict[str, list]) -> dict[str, subprocess.CompletedProcess]:
    """The commands at the same time (each is mostly its imports)."""
    procs = {
        k: subprocess.Popen(
            [sys.executable, "-m", "kaoffline.cli.main", *map(str, a)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=ENV,
        )
        for k, a in argvs.items()
    }
    out = {}
    for k, p in procs.items():
        stdout, stderr = p.communicate(timeout=300)
        out[k] = subprocess.CompletedProcess(p.args, p.returncode, stdout, stderr)
    return out


def test_every_writer_is_refused_while_another_holds_its_target_and_writes_nothing(inputs, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    cmds = commands(inputs, out)
    holder = hold(*(target for _, target, _, _ in cmds.values()))
    try:
        held_files = sorted(os.listdir(out))
        assert held_files == sorted(f".{target.name}.lock" for _, target, _, _ in cmds.values())
        results = run_all({k: a for k, (a, _, _, _) in cmds.items()})
        for name, (_, target, flag, others) in cmds.items():
            r = results[name]
            assert r.returncode == 2, (name, r.stdout, r.stderr)
            line = one_line(r)
            assert line.startswith(
                f"ka {name.split(' --')[0]}: error: {target} is being written by pid {holder.pid} ("
            ), line
            assert line.endswith(f"; wait for it or choose another {flag}"), line
            assert not target.exists() and not any(p.exists() for p in others), name
        assert sorted(os.listdir(out)) == held_files  # nothing else written
    finally:
        kill9(holder)
    # the killed holder's files are left, its locks are not: the writers go ahead (the others: below, slow)
    rerun_after_kill(cmds, ("collect", "train policy --record"))
    assert (out / "train-rec" / "checkpoints" / "last").is_dir()


@pytest.mark.slow
def test_every_writer_goes_ahead_once_the_holder_is_killed(inputs, tmp_path):
    cmds = commands(inputs, tmp_path)
    kill9(hold(*(target for _, target, _, _ in cmds.values())))
    # (reproduce: tests/reproduce/test_reproduce_resume.py kills its driver and reruns it)
    rerun_after_kill(cmds, [k for k in cmds if k != "reproduce"])
    assert [p for p in os.listdir(tmp_path) if p.endswith(".lock")] == [".grid.lock"]  # the one not rerun


def rerun_after_kill(cmds: dict, names) -> None:
    results = run_all({k: cmds[k][0] for k in names})
    for name, r in results.items():
        assert r.returncode == 0, (name, r.stdout, r.stderr)
        assert cmds[name][1].exists()
        assert not lock_path(cmds[name][1]).exists()  # the killed holder's file, taken over and removed
