"""Start-up cost of a whole `ka train policy` process, against the Python + torch floor, measured in one run.

    .venv/bin/python bench/startup.py                        # this checkout
    .venv/bin/python bench/startup.py --tree ../old-checkout  # and another checkout beside it (its kaoffline, this venv)

A 1-cycle FetchPush epoch (2 episodes, 40 updates, 20 test episodes) is ~1 s of work, so the
rest of the process's wall time is start-up and the end of the run (checkpoint, curves.png):
what a whole `ka train policy --epochs 1` pays on top of its epoch. The floor is a process that
imports torch and nothing else. The trees alternate, `--repeats` times, so that the machine's
drift falls on both.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]


def wall(cmd: list[str], tree: Path) -> float:
    env = dict(os.environ, HF_HUB_OFFLINE="1", MUJOCO_GL="egl", PYTHONPATH=str(tree))
    start = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, cwd=tree, env=env)
    return time.perf_counter() - start


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--tree", action="append", default=[], help="another checkout to time beside this one (repeatable)")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    trees = [HERE, *(Path(t).resolve() for t in args.tree)]
    work = Path(tempfile.mkdtemp(prefix="kaoffline-bench-startup-"))
    times: dict[str, list[float]] = {"python + import torch": []}
    try:
        for _ in range(args.repeats):
            times["python + import torch"].append(wall([sys.executable, "-c", "import torch"], HERE))
            for tree in trees:
                out = work / f"run-{len(list(work.iterdir()))}"
                cmd = [
                    sys.executable,
                    "-m",
                    "kaoffline.cli.main",
                    "train",
                    "policy",
                    "--env",
                    "FetchPush-v4",
                    "--epochs",
                    "1",
                    "--cycles",
                    "1",
                    "--no-progress",
                    "--out",
                    str(out),
                ]
                times.setdefault(f"ka train policy, 1 cycle: {tree}", []).append(wall(cmd, tree))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print(f"wall s of whole processes, median of {args.repeats} (all runs)")
    for name, ts in times.items():
        print(f"  {name:60s} {statistics.median(ts):6.2f}   ({', '.join(f'{t:.2f}' for t in ts)})")


if __name__ == "__main__":
    from kaoffline.cpu import describe

    print(f"CPU: {describe()}", flush=True)  # a figure without its CPU is not comparable
    main()
