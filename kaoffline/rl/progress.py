"""A run's curves on disk: `progress.csv` (one row per epoch; written by `write_progress`, read by
`read_progress`) and `curves.png` (the paper's Figs. 10-11 for one run, or test success of several
runs on one plot). No torch here: reports and notebooks draw runs without loading the trainer."""

from __future__ import annotations

import csv
import io
from pathlib import Path

from kaoffline.data.schema import DataError
from kaoffline.rl.config import PROGRESS_COLUMNS

# columns added after the first runs: an older progress.csv lacks them, or (rewritten from an older
# history) leaves them empty; they read NaN
LATER_COLUMNS = ("rollout_procs",)


def write_progress(run: Path, history: list[dict]) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=PROGRESS_COLUMNS, extrasaction="ignore")
    w.writeheader()
    w.writerows(history)
    tmp = run / ".progress.csv.tmp"
    tmp.write_text(buf.getvalue())
    tmp.replace(run / "progress.csv")


def read_progress(path: str | Path, missing_ok: bool = False) -> list[dict[str, float]]:
    """progress.csv's rows as {column: number}, the columns of PROGRESS_COLUMNS (docs/training.md).
    A file cut short, a column missing from the header (but LATER_COLUMNS) or a value that is not a
    number is a DataError naming the file; `missing_ok`: no file is no rows."""
    path = Path(path)
    try:
        text = path.read_text()
        reader = csv.DictReader(io.StringIO(text, newline=""))
        rows, header = list(reader), reader.fieldnames or []
    except FileNotFoundError as e:
        if missing_ok:
            return []
        raise DataError(
            f"{path}: no such file ({e.strerror}); expected the progress.csv `ka train policy` writes"
        ) from None
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        raise DataError(f"{path}: not a readable CSV file ({' '.join(str(e).split())[:100]})") from None
    if not text.endswith("\n"):  # the writer ends every row: a cut file is not read as fewer epochs
        raise DataError(
            f"{path}: {'is empty' if not text else 'ends inside a row (truncated?)'}; expected a header "
            f"and rows, each ending with a newline"
        )
    missing = [c for c in PROGRESS_COLUMNS if c not in header and c not in LATER_COLUMNS]
    if missing:
        raise DataError(f"{path}: no column {missing[0]!r} in its header (expected {', '.join(PROGRESS_COLUMNS)})")
    out = []
    for i, row in enumerate(rows):
        values = {}
        for c in PROGRESS_COLUMNS:
            v = row.get(c, "") if c in LATER_COLUMNS else row[c]
            if v == "" and c in LATER_COLUMNS:
                values[c] = float("nan")
                continue
            try:
                values[c] = float(v)
            except (TypeError, ValueError):
                raise DataError(f"{path}: row {i + 1} column {c!r} is {v!r}, expected a number") from None
        out.append(values)
    return out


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
