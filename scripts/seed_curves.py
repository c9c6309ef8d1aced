"""Runs of several configurations over seeds on one plot: smoothed test success per run and the
median over seeds of each configuration (the paper's Fig. 10 is such a median), and a table of
when each run crosses 0.5 and 0.9 and where it ends.

    .venv/bin/python scripts/seed_curves.py --run none:0=results/train/push-none-final-s0-progress.csv \
        --run ca1:0=results/train/push-ca1-final-s0-progress.csv ... --smooth 10 --out results/train/push-seeds

Each --run is CONFIG:SEED=progress.csv (a run directory's progress.csv, or a copy of it).
Writes OUT/curves.png and OUT/table.md.
"""

from __future__ import annotations

import argparse
import csv
from collections import defaultdict
from pathlib import Path

import numpy as np

from kaoffline.plotting import pyplot


def moving_average(x: np.ndarray, n: int) -> np.ndarray:
    """Mean of the last n values at each epoch (fewer at the start)."""
    c = np.cumsum(np.insert(x, 0, 0.0))
    lo = np.maximum(np.arange(1, len(x) + 1) - n, 0)
    return (c[1:] - c[lo]) / (np.arange(1, len(x) + 1) - lo)


def first_epoch_above(ma: np.ndarray, level: float) -> str:
    hit = np.flatnonzero(ma >= level - 1e-9)  # a mean of tenths that is 0.9 may be 0.8999...
    return str(hit[0] + 1) if len(hit) else "-"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--run", action="append", required=True, help="CONFIG:SEED=progress.csv (repeatable)")
    ap.add_argument("--smooth", type=int, default=10, help="moving average of test success over this many epochs")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    runs: dict[str, dict[str, dict[str, np.ndarray]]] = defaultdict(dict)
    for spec in args.run:
        name, _, path = spec.partition("=")
        config, _, seed = name.partition(":")
        if not path or not seed:
            raise SystemExit(f"--run {spec}: expected CONFIG:SEED=progress.csv")
        rows = list(csv.DictReader(Path(path).open()))
        runs[config][seed] = {
            k: np.array([float(r[k]) for r in rows]) for k in ("epoch", "test_success_rate", "mean_q")
        }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    plt = pyplot()
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    table = [
        f"| run | epochs | MA{args.smooth} >= 0.5 at | MA{args.smooth} >= 0.9 at | MA50 at the end | last mean Q |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for color, (config, seeds) in zip(plt.rcParams["axes.prop_cycle"].by_key()["color"], runs.items()):
        smoothed = []
        for seed, r in seeds.items():
            ma = moving_average(r["test_success_rate"], args.smooth)
            smoothed.append(ma)
            a.plot(r["epoch"], ma, color=color, alpha=0.35, lw=1)
            b.plot(r["epoch"], r["mean_q"], color=color, alpha=0.35, lw=1)
            table.append(
                f"| {config} seed {seed} | {len(ma)} | {first_epoch_above(ma, 0.5)} | {first_epoch_above(ma, 0.9)} | "
                f"{moving_average(r['test_success_rate'], 50)[-1]:.1%} | {r['mean_q'][-1]:.2f} |"
            )
        n = min(len(s) for s in smoothed)
        median = np.median(np.stack([s[:n] for s in smoothed]), axis=0)
        a.plot(np.arange(1, n + 1), median, color=color, lw=2.2, label=f"{config}: median of {len(smoothed)} seeds")
        table.append(
            f"| **{config}, median of the seeds' curves** | {n} | {first_epoch_above(median, 0.5)} | "
            f"{first_epoch_above(median, 0.9)} | | |"
        )
    a.set(
        xlabel="epoch",
        ylabel=f"test success, {args.smooth}-epoch moving average",
        ylim=(-0.02, 1.02),
        title="test success (thin: one seed)",
    )
    a.legend()
    b.set(xlabel="epoch", ylabel="mean Q (test episodes)", title="mean Q")
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=110)
    plt.close(fig)
    (out / "table.md").write_text("\n".join(table) + "\n")
    print("\n".join(table))


if __name__ == "__main__":
    main()
