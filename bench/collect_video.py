"""What `ka collect --camera front` costs: bytes per episode and episodes/s, with and without.

    .venv/bin/python bench/collect_video.py [--env FetchPush-v4] [--episodes 20] [--rounds 2] [--size 256]

Collections of the same episodes (same seed) with and without the camera, interleaved in one run
(without, with, without, with, ...: a machine whose load changes meanwhile weighs on both), each
into a folder of its own, timed in wall seconds from the call to the written dataset (the worker
pool's start included). Prints the CPU first, then per collection its episodes/s and the bytes
of the whole dataset per episode, and the medians' ratios.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _bytes(root: Path) -> tuple[int, int]:
    """(bytes of every file of the dataset, bytes of its videos)."""
    files = [p for p in root.rglob("*") if p.is_file()]
    return sum(p.stat().st_size for p in files), sum(p.stat().st_size for p in files if p.suffix == ".mp4")


def main() -> None:
    from kaoffline.collect import CollectConfig, collect
    from kaoffline.cpu import describe

    p = argparse.ArgumentParser()
    p.add_argument("--env", default="FetchPush-v4")
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--size", type=int, default=256)
    p.add_argument("--workers", type=int, default=1)
    a = p.parse_args()
    print(f"CPU: {describe()}", flush=True)  # a figure without its CPU is not comparable
    print(f"{a.env}, scripted policy, {a.episodes} episodes, {a.workers} worker(s), camera {a.size}x{a.size}")
    rates: dict[str, list[float]] = {"without": [], "with": []}
    sizes: dict[str, tuple[int, int]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(a.rounds):
            for kind in ("without", "with"):
                out = Path(tmp) / f"{kind}-{r}"
                cfg = CollectConfig(
                    env_id=a.env,
                    out=str(out),
                    episodes=a.episodes,
                    policy="scripted",
                    seed=0,
                    workers=a.workers,
                    camera="front" if kind == "with" else None,
                    camera_size=a.size,
                )
                t = time.perf_counter()
                collect(cfg, progress=False)
                seconds = time.perf_counter() - t
                rates[kind].append(a.episodes / seconds)
                sizes[kind] = _bytes(out)
                total, video = sizes[kind]
                print(
                    f"  round {r} {kind:7s} camera: {a.episodes / seconds:6.2f} episodes/s, "
                    f"{total / a.episodes / 1e3:8.1f} kB/episode ({video / a.episodes / 1e3:.1f} kB of it video)",
                    flush=True,
                )
    w, wo = statistics.median(rates["with"]), statistics.median(rates["without"])
    print(f"median episodes/s: without {wo:.2f}, with {w:.2f}: the camera runs at {w / wo:.2f}x the speed")
    print(
        f"bytes per episode: without {sizes['without'][0] / a.episodes / 1e3:.1f} kB, "
        f"with {sizes['with'][0] / a.episodes / 1e3:.1f} kB: {sizes['with'][0] / sizes['without'][0]:.1f}x"
    )


if __name__ == "__main__":
    main()
