"""Resume (slow: three real invocations, ~1 min each on 2 cores): kill -9 of the command mid-grid,
then the same command gives every run's epochs once; a run that crashes is retried from its
checkpoint and does not stop the others."""

import json
import os
import shutil
import signal
import tempfile
import time

import pandas as pd
import pytest
from reproduce_helpers import (
    epochs_of,
    ka_reproduce,
    kill_ray_processes,
    ray_processes,
    start_ka_reproduce,
    wait_for,
    write_spec,
)

pytestmark = pytest.mark.slow
RUNS = ("none-s0", "ca1-s0", "none-s1", "ca1-s1")


@pytest.fixture(scope="module")
def killed_then_resumed(tmp_path_factory):
    ray_dir = tempfile.mkdtemp(prefix="kr", dir="/tmp")
    root = tmp_path_factory.mktemp("resume")
    spec, out = write_spec(root), root / "out"
    args = (spec, "--out", out, "--epochs", 8, "--no-progress")
    proc = start_ka_reproduce(ray_dir, *args)
    try:
        wait_for(lambda: any(epochs_of(out / "reach" / r) for r in RUNS), 300, "a run's first epoch")
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    at_kill = {r: epochs_of(out / "reach" / r) for r in RUNS}
    # Ray's workers die with the driver (the raylet is its child, they are the raylet's): within seconds
    # no process of that session writes into the run directories any more
    wait_for(
        lambda: not any("ImplicitFunc" in _name(p) for p in ray_processes(ray_dir)), 30, "the trial processes to end"
    )
    settled = [{r: epochs_of(out / "reach" / r) for r in RUNS}]
    time.sleep(3)
    settled.append({r: epochs_of(out / "reach" / r) for r in RUNS})
    resumed = ka_reproduce(ray_dir, *args)
    yield {"ray_tmp": ray_dir, "spec": spec, "out": out, "at_kill": at_kill, "settled": settled, "resumed": resumed}
    kill_ray_processes(ray_dir)
    shutil.rmtree(ray_dir, ignore_errors=True)


def _name(pid: int) -> str:
    try:
        return open(f"/proc/{pid}/cmdline", "rb").read().decode(errors="replace")
    except OSError:
        return ""


@pytest.mark.timeout(900)
def test_kill_9_then_the_same_command_gives_every_epoch_once(killed_then_resumed):
    k = killed_then_resumed
    assert any(0 < len(e) < 8 for e in k["at_kill"].values()), f"no run was cut mid-way: {k['at_kill']}"
    assert k["settled"][0] == k["settled"][1], "something still trains after the kill"
    # at most the epoch in flight at the kill was lost or finished after it
    assert all(len(k["settled"][0][r]) - len(k["at_kill"][r]) in (0, 1) for r in RUNS)
    r = k["resumed"]
    assert r.returncode == 0, r.stdout + r.stderr
    for run in RUNS:
        assert epochs_of(k["out"] / "reach" / run) == list(range(1, 9)), run
        assert (k["out"] / "reach" / run / "eval-last" / "eval.json").exists()


@pytest.mark.timeout(900)
def test_a_crashing_run_is_retried_and_does_not_stop_the_others(killed_then_resumed):
    k = killed_then_resumed
    out = k["out"]
    # a checkpoint that cannot be read: continuing this run fails each time it is tried
    (out / "reach" / "none-s1" / "checkpoints" / "last" / "trainer.json").write_text("{")
    r = ka_reproduce(k["ray_tmp"], k["spec"], "--out", out, "--epochs", 9, "--max-failures", 1, "--no-progress")
    assert r.returncode == 1, r.stdout + r.stderr
    assert "reach/none-s1  crashed (" in r.stdout and "retrying from its last checkpoint (1 of 1)" in r.stdout, r.stdout
    assert "reach/none-s1  failed (" in r.stdout and "1 runs failed after their retries: reach/none-s1" in r.stdout
    assert "Traceback" not in r.stdout + r.stderr
    for run in ("none-s0", "ca1-s0", "ca1-s1"):
        assert epochs_of(out / "reach" / run) == list(range(1, 10)), run
    assert epochs_of(out / "reach" / "none-s1") == list(range(1, 9))
    # its evaluations stay, of 8 epochs: stale for a 9-epoch target, so it is not finished
    assert json.loads((out / "reach" / "none-s1" / "eval-best" / "evaluated.json").read_text())["epochs_trained"] == 8
    results = pd.read_csv(out / "report" / "results.csv")
    assert results.set_index("method").loc["none", "unfinished"] == "s1: epoch 8/9"
    assert results.set_index("method").loc["ca1", "best_n"] == 2
    assert os.path.exists(out / "report" / "report.md")
