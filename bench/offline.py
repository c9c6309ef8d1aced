"""One offline epoch of our `td3bc` against d3rlpy 2.8's TD3+BC, whole process, interleaved in one run.

    python3 -m uv sync --frozen --inexact --group peer
    .venv/bin/python bench/offline.py --dataset datasets/offline/push-medium --rounds 3

An epoch is 2000 updates of 256 rows from a FetchPush dataset; both sides have 3 x 256 ReLU actor
and critic(s), Adam 1e-3, gamma 0.98, one thread (torch.set_num_threads(1); ours
--learner-threads 1). Ours: `ka train policy --mode offline --objective td3bc --her final --epochs 1
--test-episodes 1 --precision fp32` (start-up, the dataset into the replay buffer, HER relabelling
in each minibatch, one test episode, the checkpoint). d3rlpy: a process that loads the same
dataset's Minari export (made once, before the timing) with `to_d3rlpy` and runs `fit` for 2000
steps with no evaluator and no logger. d3rlpy's TD3+BC is TD3's: twin critics and an actor update
every second step, which is what it is; `--twin` adds ours on the same algorithm (`--objective
td3bc-twin --action-l2 0`: twin critics, smoothed target action, the actor every second update, no
action penalty), the like-for-like row. Wall seconds of each process; the median over the rounds;
the ratio. Also printed: d3rlpy's own time per update (its `time_step` metric) x 2000.

Target (issue 27): ours >= 2x faster. Run with the machine otherwise idle (stop the grid).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

D3RLPY_EPOCH = """
import json, logging, sys, time
sys.path.insert(0, {scripts!r})
import structlog, torch
structlog.configure(wrapper_class=structlog.make_filtering_bound_logger(logging.WARNING))
torch.set_num_threads(1)
from d3rlpy.logging import NoopAdapterFactory
from kaoffline.data.minari_io import to_d3rlpy
from peer_d3rlpy import build
dataset = to_d3rlpy({minari!r})
algo = build("td3bc", 0)
start = time.perf_counter()
(_, metrics), = algo.fit(dataset, n_steps={updates}, n_steps_per_epoch={updates}, logger_adapter=NoopAdapterFactory(),
                         show_progress=False, save_interval=10**9)
print(json.dumps({{"fit_s": time.perf_counter() - start, "time_step": metrics["time_step"]}}))
"""


# each of our objectives' flags beyond the shared ones: TD3+BC as published has no action penalty
# (ours keeps DDPG+HER's by default); the td3bc row is our own objective as it ships
OBJECTIVE_FLAGS = {"td3bc": (), "td3bc-twin": ("--action-l2", "0")}


def ours(dataset: str, work: Path, updates: int, precision: str = "fp32", objective: str = "td3bc") -> float:
    out = work / f"ours-{len(list(work.iterdir()))}"
    cycles = updates // 40
    start = time.perf_counter()
    subprocess.run(
        [
            sys.executable,
            "-m",
            "kaoffline.cli.main",
            "train",
            "policy",
            "--env",
            "FetchPush-v4",
            "--mode",
            "offline",
            "--objective",
            objective,
            *OBJECTIVE_FLAGS[objective],
            "--her",
            "final",
            "--dataset",
            dataset,
            "--epochs",
            "1",
            "--cycles",
            str(cycles),
            "--batches",
            "40",
            "--test-episodes",
            "1",
            "--precision",
            precision,
            "--learner-threads",
            "1",
            "--out",
            str(out),
            "--no-progress",
        ],
        check=True,
        capture_output=True,
    )
    return time.perf_counter() - start


def d3rlpy(minari: Path, updates: int) -> tuple[float, dict]:
    code = D3RLPY_EPOCH.format(scripts=str(ROOT / "scripts"), minari=str(minari), updates=updates)
    start = time.perf_counter()
    r = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
    return time.perf_counter() - start, json.loads(r.stdout.strip().splitlines()[-1])


def main() -> None:
    from kaoffline.cpu import describe, native_bf16

    print(f"CPU: {describe()}", flush=True)
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dataset", default="datasets/offline/push-medium", help="a kaoffline FetchPush dataset")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--updates", type=int, default=2000)
    p.add_argument("--twin", action="store_true", help="also ours on TD3+BC's own algorithm (td3bc-twin)")
    args = p.parse_args()
    from kaoffline.data import convert

    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        (work / "runs").mkdir()
        minari = work / "minari" / "kaoffline" / "bench-v0"
        convert(args.dataset, minari, to="minari")
        a, b, c, tw, steps = [], [], [], [], []
        bf16 = native_bf16()  # then also the default here (`--precision auto`: bf16 on the CPU's bf16 units)
        for i in range(args.rounds):  # interleaved: a drift of the machine's speed hits both sides alike
            a.append(ours(args.dataset, work / "runs", args.updates))
            t, m = d3rlpy(minari, args.updates)
            b.append(t)
            steps.append(m["time_step"] * args.updates)
            if bf16:
                c.append(ours(args.dataset, work / "runs", args.updates, precision="bf16"))
            if args.twin:
                tw.append(ours(args.dataset, work / "runs", args.updates, objective="td3bc-twin"))
            print(
                f"round {i + 1}: ours {a[-1]:.1f} s, d3rlpy {b[-1]:.1f} s (its fit {m['fit_s']:.1f} s, "
                f"time_step x {args.updates} = {steps[-1]:.1f} s)"
                + (f", ours bf16 {c[-1]:.1f} s" if c else "")
                + (f", ours td3bc-twin {tw[-1]:.1f} s" if tw else ""),
                flush=True,
            )
    mo, md = statistics.median(a), statistics.median(b)
    print(
        f"one offline epoch ({args.updates} updates of 256 rows), whole process, median of {args.rounds}: "
        f"ours td3bc {mo:.1f} s, d3rlpy TD3+BC {md:.1f} s: ours {md / mo:.2f}x faster (target >= 2x)"
    )
    if c:
        mc = statistics.median(c)
        print(f"ours td3bc in bf16 (this CPU's `auto`; d3rlpy has no bf16 path): {mc:.1f} s, {md / mc:.2f}x d3rlpy's")
    if tw:
        mt = statistics.median(tw)
        print(f"ours td3bc-twin (d3rlpy's algorithm, fp32): {mt:.1f} s, {md / mt:.2f}x d3rlpy's")


if __name__ == "__main__":
    main()
