"""A run's curves on disk: `progress.csv` (one row per epoch) and `curves.png` (the paper's
Figs. 10-11 for one run, or test success of several runs on one plot). No torch here: reports
and notebooks draw runs without loading the trainer."""

from __future__ import annotations

import csv
import io
from pathlib import Path

from kaoffline.rl.config import PROGRESS_COLUMNS


def write_progress(run: Path, history: list[dict]) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=PROGRESS_COLUMNS, extrasaction="ignore")
    w.writeheader()
    w.writerows(history)
    tmp = run / ".progress.csv.tmp"
    tmp.write_text(buf.getvalue())
    tmp.replace(run / "progress.csv")


def plot_curves(histories: dict[str, list[dict]], path: Path, title: str) -> None:
    """Success and mean Q per epoch (the paper's Figs. 10-11) of one run (test and exploring train
    success) or of several runs on one plot (test success of each)."""
    from kaoffline.plotting import file_figure

    fig = file_figure(figsize=(10, 3.6))
    a, b = fig.subplots(1, 2)
    for name, history in histories.items():
        epochs = [h["epoch"] for h in history]
        label = "test" if len(histories) == 1 else name
        a.plot(epochs, [h["test_success_rate"] for h in history], marker=".", label=label)
        if len(histories) == 1:
            a.plot(epochs, [h["train_success_rate"] for h in history], marker=".", alpha=0.6, label="train (exploring)")
        b.plot(epochs, [h["mean_q"] for h in history], marker=".", label=label)
    a.set(xlabel="epoch", ylabel="success rate", ylim=(-0.02, 1.02), title=title)
    a.legend()
    b.set(xlabel="epoch", ylabel="mean Q (test episodes)", title="mean Q")
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=110)
    tmp.replace(path)
