"""`ka reproduce --address` on a real two-node Ray cluster on this machine (slow: a few minutes on
2 busy cores).

The cluster is made with Ray's own CLI: `ray start --head --num-cpus 1`, then a second node joined
with `ray start --address HEAD --num-cpus 1`, each with its own --temp-dir (under one private
folder) and its own ports, picked free below the kernel's ephemeral range so that no other process
of the machine takes them meanwhile. Two FetchReach runs of one CPU each: one trains on each node.
The worker node's raylet is killed once its run has three epochs; Tune retries that trial, which
continues from the run's last checkpoint on the head node. Then `ray stop` ends the cluster.

`ray stop` stops every Ray process it can see, by name (raylet, gcs_server, `ray::...`), whoever
started it: run as is, it would end any other Ray session of the machine too (the paper grid runs
on this one in the background). So the cluster lives in a PID namespace of its own (`unshare
--pid`, whose first process only reaps), and `ray start` / `ray stop` run inside it (`nsenter`),
where they see this cluster's processes alone. The network is the machine's: the driver, outside,
reaches the head node's GCS port as on any cluster. Killing the namespace's first process ends
whatever is left in it, which is the cleanup.
"""

from __future__ import annotations

import ctypes
import json
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from reproduce_helpers import epochs_of, wait_for, write_spec

pytestmark = pytest.mark.slow

EPOCHS = 12
KILL_AFTER = 3  # epochs of the worker node's run before its raylet is killed (the first ones reported by then)
RUNS = ("reach/none-s0", "reach/none-s1")

# FetchReach, 1 method x 2 seeds of 1 CPU each (no predictor to build), a few seconds an epoch
SPEC = f"""
[defaults]
her = "final"
distribution_length = 5
offset_length = "auto"
min_nominations = 2
epochs = {EPOCHS}
eval_episodes = 4
cycles = 2
batches = 2
test_episodes = 2
episodes_per_worker = 2
precision = "fp32"

[experiments.reach]
env = "FetchReach-v4"
zone = "all"
workers = 1
methods = ["none"]
seeds = [0, 1]
"""

REPO = Path(__file__).resolve().parents[2]
RAY = str(Path(sys.executable).parent / "ray")
# the namespace's first process: it only reaps the processes `ray start` leaves to it
REAPER = "import os, time\nwhile True:\n    try:\n        os.wait()\n    except ChildProcessError:\n        time.sleep(0.2)\n"


# -- the machine ----------------------------------------------------------------------------------
def _port_block(size: int) -> int:
    """The first of `size` consecutive free TCP ports below the ephemeral range (port-0 binds of
    other processes never land there)."""
    low = int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    rng = random.Random()
    for _ in range(200):
        base = rng.randrange(20000, low - size)
        socks = []
        try:
            for port in range(base, base + size):
                s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                socks.append(s)
                s.bind(("", port))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise AssertionError(f"no {size} free consecutive ports below {low}")


def _die_with_parent() -> None:
    """In a child before exec: SIGKILL when the test process dies, however it dies."""
    ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


def _cmdline(pid: int) -> list[str]:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
    except OSError:
        return []


def _pids() -> list[int]:
    return [int(p.name) for p in Path("/proc").iterdir() if p.name.isdigit()]


def _raylet(temp_dir: str) -> tuple[int, str] | None:
    """(pid, node id) of the raylet of the node started with `temp_dir`, if one runs."""
    for pid in _pids():
        args = _cmdline(pid)
        if args and args[0].endswith("/raylet") and f"--temp_dir={temp_dir}" in args:
            node = next(a.split("=", 1)[1] for a in args if a.startswith("--node_id="))
            return pid, node
    return None


def _pid_ns(pid: int) -> str | None:
    try:
        return os.readlink(f"/proc/{pid}/ns/pid")
    except OSError:
        return None


def _in_namespace(init: int) -> list[int]:
    ns = _pid_ns(init)
    return [p for p in _pids() if p != init and _pid_ns(p) == ns]


def _child(pid: int) -> int | None:
    try:
        kids = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except OSError:
        return None
    return int(kids[0]) if kids else None


def _descendants(pid: int) -> list[int]:
    todo, found = [pid], []
    while todo:
        p = todo.pop()
        try:
            kids = [int(k) for k in Path(f"/proc/{p}/task/{p}/children").read_text().split()]
        except OSError:
            kids = []
        found += kids
        todo += kids
    return found


def _locks_held(pids: list[int], out: Path) -> set[str]:
    """The runs whose lock (`--out/<experiment>/.<run>.lock`) one of `pids` holds open."""
    runs = set()
    for pid in pids:
        try:
            fds = list(Path(f"/proc/{pid}/fd").iterdir())
        except OSError:
            continue
        for fd in fds:
            try:
                target = Path(os.readlink(fd))
            except OSError:
                continue
            if target.parent.parent == out.resolve() and target.name.startswith(".") and target.name.endswith(".lock"):
                runs.add(f"{target.parent.name}/{target.name[1 : -len('.lock')]}")
    return runs


def _results(out: Path, run: str) -> list[dict]:
    """Every result Tune logged for the run's trial (its result.json, appended by each attempt)."""
    rows = []
    for f in sorted((out / "ray").glob(f"*/{run.replace('/', '-')}/result.json")):
        for line in f.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:  # a line being written
                pass
    return rows


def _train_epochs(rows: list[dict], node: str) -> list[int]:
    return [int(r["epoch"]) for r in rows if r.get("phase") == "train" and r.get("node_id") == node]


# -- the scenario ---------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def cluster_run(tmp_path_factory):
    if not (shutil.which("unshare") and shutil.which("nsenter")):
        pytest.skip("unshare and nsenter (util-linux) are needed to run `ray stop` beside other Ray sessions")
    probe = subprocess.run(["unshare", "--pid", "--fork", "--mount-proc", "true"], capture_output=True, text=True)
    if probe.returncode != 0:
        pytest.skip(
            f"a PID namespace of its own is needed to run `ray stop` beside other Ray sessions: "
            f"unshare --pid: {probe.stderr.strip()}"
        )
    root = tempfile.mkdtemp(prefix="krc", dir="/tmp")  # short: Ray's socket paths must stay under 108 characters
    head_tmp, worker_tmp = os.path.join(root, "head"), os.path.join(root, "worker")
    work = tmp_path_factory.mktemp("cluster")
    spec, out = write_spec(work, SPEC), work / "out"
    env = {**os.environ, "RAY_TMPDIR": root, "RAY_USAGE_STATS_ENABLED": "0", "PYTHONUNBUFFERED": "1"}
    seen = {"root": root, "out": out}

    # --kill-child: the namespace ends with unshare, and unshare with this process
    ns = subprocess.Popen(
        ["unshare", "--pid", "--fork", "--mount-proc", "--kill-child", sys.executable, "-c", REAPER],
        preexec_fn=_die_with_parent,
    )
    driver = log = None
    try:
        wait_for(lambda: _child(ns.pid) is not None, 30, "the namespace's first process")
        init = _child(ns.pid)
        seen["init"] = init

        def inside(*cmd, timeout: float) -> subprocess.CompletedProcess:
            return subprocess.run(
                ["nsenter", "--target", str(init), "--pid", "--mount", "--", *cmd],
                cwd=REPO,
                env=env,
                capture_output=True,
                text=True,
                timeout=timeout,
            )

        base = _port_block(200)
        head_ports = {
            "--port": base,
            "--dashboard-port": base + 2,
            "--node-manager-port": base + 3,
            "--object-manager-port": base + 4,
            "--dashboard-agent-listen-port": base + 5,
            "--dashboard-agent-grpc-port": base + 6,
            "--metrics-export-port": base + 7,
            "--runtime-env-agent-port": base + 8,
            "--min-worker-port": base + 100,
            "--max-worker-port": base + 149,
        }
        worker_ports = {
            "--node-manager-port": base + 13,
            "--object-manager-port": base + 14,
            "--dashboard-agent-listen-port": base + 15,
            "--dashboard-agent-grpc-port": base + 16,
            "--metrics-export-port": base + 17,
            "--runtime-env-agent-port": base + 18,
            "--min-worker-port": base + 150,
            "--max-worker-port": base + 199,
        }
        common = ["--num-cpus", "1", "--object-store-memory", str(100 * 2**20), "--disable-usage-stats"]

        def flags(ports: dict) -> list[str]:
            return [str(x) for kv in ports.items() for x in kv]

        r = inside(
            RAY,
            "start",
            "--head",
            "--include-dashboard",
            "false",
            "--temp-dir",
            head_tmp,
            *common,
            *flags(head_ports),
            timeout=240,
        )
        assert r.returncode == 0, r.stdout + r.stderr
        address = Path(head_tmp, "ray_current_cluster").read_text().strip()
        assert address.endswith(f":{base}"), address
        r = inside(
            RAY, "start", "--address", address, "--temp-dir", worker_tmp, *common, *flags(worker_ports), timeout=240
        )
        assert r.returncode == 0, r.stdout + r.stderr
        head, worker = _raylet(head_tmp), _raylet(worker_tmp)
        assert head and worker, (head, worker)
        seen.update(address=address, head=head[1], worker=worker[1])
        # both nodes registered with the GCS, one CPU each (asked of the cluster as any driver would)
        r = subprocess.run(
            [
                sys.executable,
                "-c",
                "import json, ray; ray.init(address=%r, log_to_driver=False); "
                "print(json.dumps({n['NodeID']: n['Resources'].get('CPU') for n in ray.nodes() if n['Alive']}))"
                % address,
            ],
            env=env,
            capture_output=True,
            text=True,
            timeout=180,
        )
        assert r.returncode == 0, r.stdout + r.stderr
        assert json.loads(r.stdout.strip().splitlines()[-1]) == {head[1]: 1.0, worker[1]: 1.0}

        log = open(work / "ka.log", "w")
        started = time.monotonic()
        driver = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "kaoffline.cli.main",
                "reproduce",
                str(spec),
                "--out",
                str(out),
                "--address",
                address,
                "--no-progress",
            ],
            stdout=log,
            stderr=subprocess.STDOUT,
            cwd=REPO,
            env=env,
            preexec_fn=_die_with_parent,
        )

        def on_worker() -> str | None:
            """The run the worker node trains once it has KILL_AFTER epochs: the one whose lock a
            process of that node holds (Tune's result.json reaches --out/ray only when Tune syncs it)."""
            if driver.poll() is not None:
                raise AssertionError(
                    f"ka reproduce ended (rc {driver.returncode}) before a run trained "
                    f"{KILL_AFTER} epochs on the worker node:\n{(work / 'ka.log').read_text()}"
                )
            for run in _locks_held(_descendants(worker[0]), out):
                if len(epochs_of(out / run)) >= KILL_AFTER:
                    return run
            return None

        wait_for(on_worker, 600, f"{KILL_AFTER} epochs of a run on the worker node", poll=0.1)
        killed = on_worker()
        assert killed and _raylet(worker_tmp) == worker  # still that node's raylet, and nothing else is killed
        os.kill(worker[0], signal.SIGKILL)
        seen.update(killed=killed, at_kill=epochs_of(out / killed), kill_s=time.monotonic() - started)
        wait_for(lambda: _raylet(worker_tmp) is None, 30, "the worker raylet to end")
        seen["rc"] = driver.wait(timeout=900)
        seen["wall_s"] = time.monotonic() - started
        seen["log"] = (work / "ka.log").read_text()
        seen["epochs"] = {run: epochs_of(out / run) for run in RUNS}
        seen["results"] = {run: _results(out, run) for run in RUNS}

        seen["before_stop"] = _in_namespace(init)
        seen["stop"] = inside(RAY, "stop", timeout=180)
        time.sleep(1)
        seen["after_stop"] = _in_namespace(init)
        seen["ours_after_stop"] = [p for p in _pids() if any(root in a for a in _cmdline(p))]
        try:
            socket.create_connection(("127.0.0.1", base), timeout=3).close()
            seen["gcs_answers"] = True
        except OSError:
            seen["gcs_answers"] = False
        print(f"\ncluster run: {c_summary(seen)}")
        yield seen
    finally:
        if driver is not None and driver.poll() is None:
            driver.kill()
            driver.wait()
        if log is not None:
            log.close()
        ns.kill()  # --kill-child: the namespace's first process, and with it everything in the namespace
        ns.wait()
        shutil.rmtree(root, ignore_errors=True)


def c_summary(seen: dict) -> str:
    return (
        f"{seen['killed']} killed on the worker node at epoch {len(seen['at_kill'])}/{EPOCHS}, "
        f"{seen['kill_s']:.0f} s into ka reproduce; ka reproduce took {seen['wall_s']:.0f} s (rc {seen['rc']})"
    )


# -- the claims -----------------------------------------------------------------------------------
@pytest.mark.timeout(2400)
def test_trials_are_placed_on_both_nodes(cluster_run):
    c = cluster_run
    assert c["rc"] == 0, c["log"]
    nodes = {r["node_id"] for rows in c["results"].values() for r in rows if r.get("phase") == "train"}
    assert nodes == {c["head"], c["worker"]}, (nodes, c["head"], c["worker"])
    other = next(run for run in RUNS if run != c["killed"])
    # one CPU a node: the other run trained on the head node from its first epoch to its last
    assert _train_epochs(c["results"][other], c["head"]) == list(range(1, EPOCHS + 1))
    assert _train_epochs(c["results"][other], c["worker"]) == []
    # every result names its node; Tune's own fields say the same machine
    assert all(r.get("node_id") in (c["head"], c["worker"]) for rows in c["results"].values() for r in rows)
    assert {r["phase"] for r in c["results"][other]} >= {"train", "eval-best", "eval-last", "done"}


@pytest.mark.timeout(2400)
def test_a_killed_node_s_trial_continues_from_its_checkpoint_on_the_node_left(cluster_run):
    c = cluster_run
    run, rows = c["killed"], c["results"][c["killed"]]
    assert c["rc"] == 0, c["log"]
    assert KILL_AFTER <= len(c["at_kill"]) < EPOCHS, c["at_kill"]
    assert f"{run}  crashed (" in c["log"] and "retrying from its last checkpoint (1 of 3)" in c["log"], c["log"]
    assert f"{run}  finished:" in c["log"], c["log"]
    before, after = _train_epochs(rows, c["worker"]), _train_epochs(rows, c["head"])
    resumed_at = after[0] - 1  # the epochs of the checkpoint the retry continued from
    # not from scratch: from the checkpoint on disk at the kill (or the one the dying trial still
    # wrote, its epoch in flight); the head node trained every epoch after it, the worker node's
    # reported epochs all before it (a reported epoch is a saved one), so none was trained twice
    assert len(c["at_kill"]) <= resumed_at <= len(c["at_kill"]) + 1, (after, c["at_kill"])
    assert after == list(range(resumed_at + 1, EPOCHS + 1)), after
    assert before == list(range(1, len(before) + 1)) and resumed_at - len(before) in (0, 1), (before, resumed_at)
    # the run's own record: epochs 1..N, each once, for both runs
    assert c["epochs"] == {r: list(range(1, EPOCHS + 1)) for r in RUNS}, c["epochs"]
    for r in RUNS:
        assert (c["out"] / r / "eval-last" / "eval.json").exists()
        assert (c["out"] / r / "eval-best" / "eval.json").exists()
    # its evaluations ran on the node left
    assert {x["node_id"] for x in rows if x.get("phase") in ("eval-best", "eval-last", "done")} == {c["head"]}


@pytest.mark.timeout(2400)
def test_ray_stop_ends_the_cluster(cluster_run):
    c = cluster_run
    assert c["before_stop"], "no process of the cluster was left to stop"
    stop = c["stop"]
    assert stop.returncode == 0, stop.stdout + stop.stderr
    assert "Stopped all" in stop.stdout + stop.stderr, stop.stdout + stop.stderr
    assert c["after_stop"] == [], [" ".join(_cmdline(p)) for p in c["after_stop"]]
    assert c["ours_after_stop"] == [], [" ".join(_cmdline(p)) for p in c["ours_after_stop"]]
    assert not c["gcs_answers"], "the head node's GCS port still answers"
