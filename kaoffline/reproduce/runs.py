"""What a run directory of the grid holds (read only), and the lock that keeps one trainer per run.

A run is finished when its progress.csv has every epoch and both evaluations (`eval-best`,
`eval-last`) are of that many epochs: each holds `evaluated.json`, written after evaluate_policy
returns, naming the epochs trained when it ran. An evaluation of a shorter budget (a run later
continued with more --epochs) is stale and redone; it is never deleted beforehand, so a run that
refuses to continue keeps what it had.
"""

from __future__ import annotations

import contextlib
import csv
import json
from dataclasses import dataclass
from pathlib import Path

from kaoffline import locks
from kaoffline.reproduce.spec import Run, SpecError

EVALS = ("best", "last")   # checkpoints/<which> -> <run>/eval-<which>
EVALUATED = "evaluated.json"


class RunLocked(locks.WriterBusy):
    """Another trainer holds this run directory."""


@dataclass
class RunState:
    epochs_done: int         # the last epoch in progress.csv (0: not started)
    epochs: int              # the target
    evaluated: tuple[bool, bool]   # eval-best, eval-last written

    @property
    def trained(self) -> bool:
        return self.epochs_done >= self.epochs

    @property
    def finished(self) -> bool:
        return self.trained and all(self.evaluated)

    @property
    def label(self) -> str:
        if self.finished:
            return "finished"
        if self.trained:
            return "trained, evaluation pending"
        return f"epoch {self.epochs_done}/{self.epochs}" if self.epochs_done else "not started"


def progress_rows(run_dir: str | Path) -> list[dict[str, float]]:
    path = Path(run_dir) / "progress.csv"
    if not path.exists():
        return []
    with path.open() as f:
        return [{k: float(v) if v not in ("", None) else float("nan") for k, v in row.items()} for row in csv.DictReader(f)]


def eval_dir(run_dir: str | Path, which: str) -> Path:
    return Path(run_dir) / f"eval-{which}"


def read_eval(run_dir: str | Path, which: str) -> dict | None:
    path = eval_dir(run_dir, which) / "eval.json"
    return json.loads(path.read_text()) if path.exists() else None


def evaluated_at(run_dir: str | Path, which: str) -> int | None:
    """The epochs trained when eval-<which> was made (None: not made, or not whole)."""
    path = eval_dir(run_dir, which) / EVALUATED
    return json.loads(path.read_text())["epochs_trained"] if path.exists() else None


def run_state(run: Run) -> RunState:
    rows = progress_rows(run.dir)
    done = int(rows[-1]["epoch"]) if rows else 0
    return RunState(done, run.epochs, tuple(bool(done) and evaluated_at(run.dir, w) == done for w in EVALS))


def check_resumable(run: Run) -> None:
    """The run directory, if it holds a run, holds this one, as far as the spec decides it: made by
    the driver before Ray starts, so that a changed setting is one line, not a failed trial.
    Settings the trainer resolves on the machine (precision `auto`, thread counts) are left to
    train_policy's own check in the trial."""
    from kaoffline.rl.config import RESUME_KEYS, resume_mismatch

    path = Path(run.dir) / "config.json"
    if not path.exists():
        if Path(run.dir).exists() and any(p.name != "checkpoints" for p in Path(run.dir).iterdir()):
            raise SpecError(f"{run.dir}: exists and is not a `ka train policy` run directory; choose another --out")
        return
    saved = json.loads(path.read_text())
    key = resume_mismatch(saved, run.train, [k for k in RESUME_KEYS if k in run.spec_keys])
    if key:
        raise SpecError(f"{path}: this run directory holds a run with {key}={json.dumps(saved.get(key))}, the spec "
                        f"asks for {key}={json.dumps(run.train.get(key))}; choose another --out (or the spec it was run with)")
    done = run_state(run).epochs_done
    if done > run.epochs:   # the report would show its numbers under the smaller budget
        raise SpecError(f"{Path(run.dir) / 'progress.csv'}: {run.id} has trained {done} epochs, more than the {run.epochs} "
                        f"asked; ask for {done} or more (--epochs), or use another --out")


def lock_path(run: Run) -> Path:
    """The run's lock: the writer lock of its run directory (kaoffline.locks), so the trial that
    holds it around train_policy re-enters the lock train_policy takes."""
    return locks.lock_path(run.dir)


@contextlib.contextmanager
def held_lock(path: Path, wait_s: float = 0.0, what: str = "run"):
    """An exclusive flock on the lock file `path` for as long as the block runs (kaoffline.locks:
    dropped by the kernel when the process dies, kill -9 included). A live holder (a trainer of an
    earlier invocation still winding down) is waited for up to `wait_s`, then refused."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with locks.held(path, wait_s, lambda h: RunLocked(f"{path}: the {what} is held by {locks.describe(h)}")):
        yield
