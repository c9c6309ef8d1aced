"""What a run directory of the grid holds (read only), and the lock that keeps one trainer per run.

A run is finished when its progress.csv has every epoch and both evaluations (`eval-best`,
`eval-last`) are of that many epochs: each holds `evaluated.json`, written after evaluate_policy
returns, naming the epochs trained when it ran. An evaluation of a shorter budget (a run later
continued with more --epochs) is stale and redone; it is never deleted beforehand, so a run that
refuses to continue keeps what it had.

A run may also be finished in its record: the copy `scripts/grid.sh export` commits (config.json,
progress.csv, eval-{best,last}/eval.json, and episodes.npz since they are exported), under the
spec's `records`. Where the run directory holds no run and the record has every epoch and both
evaluations, the run counts as finished and its results are read from the record
(`results_dir`); it has no checkpoints, so a record of fewer epochs (one in flight when its
machine went away) cannot be continued, and that run starts again from epoch 0.
"""

from __future__ import annotations

import contextlib
import json
from dataclasses import dataclass
from pathlib import Path

from kaoffline import locks
from kaoffline.reproduce.spec import Run, SpecError
from kaoffline.rl.progress import read_progress

EVALS = ("best", "last")  # checkpoints/<which> -> <run>/eval-<which>
EVALUATED = "evaluated.json"


class RunLocked(locks.WriterBusy):
    """Another trainer holds this run directory."""


@dataclass
class RunState:
    epochs_done: int  # the last epoch in progress.csv (0: not started)
    epochs: int  # the target
    evaluated: tuple[bool, bool]  # eval-best, eval-last written
    source: str = "run"  # where its results are read: "run" (the run directory) or "record"
    record_epochs: int = 0  # epochs of an unfinished record this run does not continue (no checkpoints)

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
        if self.epochs_done:
            return f"epoch {self.epochs_done}/{self.epochs}"
        if self.record_epochs:
            return f"not started; its record stopped at {self.record_epochs}/{self.epochs}, restarts at 0"
        return "not started"


def progress_rows(run_dir: str | Path) -> list[dict[str, float]]:
    """The run directory's progress.csv (kaoffline.rl.progress.read_progress); none yet: no rows."""
    return read_progress(Path(run_dir) / "progress.csv", missing_ok=True)


def eval_dir(run_dir: str | Path, which: str) -> Path:
    return Path(run_dir) / f"eval-{which}"


def read_eval(run_dir: str | Path, which: str) -> dict | None:
    path = eval_dir(run_dir, which) / "eval.json"
    return json.loads(path.read_text()) if path.exists() else None


def evaluated_at(run_dir: str | Path, which: str) -> int | None:
    """The epochs trained when eval-<which> was made (None: not made, or not whole)."""
    path = eval_dir(run_dir, which) / EVALUATED
    return json.loads(path.read_text())["epochs_trained"] if path.exists() else None


def holds_run(run: Run) -> bool:
    """The run directory holds a run (the trainer's config.json): then it, not a record, is the run."""
    return (Path(run.dir) / "config.json").is_file()


def _epochs_in(folder: Path) -> int:
    rows = progress_rows(folder)
    return int(rows[-1]["epoch"]) if rows else 0


def record_finished(run: Run) -> bool:
    """The run's record has every epoch of this spec and both evaluations (of that many epochs where
    it says: records exported before evaluated.json was lack it)."""
    if not run.record or not (Path(run.record) / "config.json").is_file():
        return False
    done = _epochs_in(Path(run.record))
    return done == run.epochs and all(
        (eval_dir(run.record, w) / "eval.json").is_file() and evaluated_at(run.record, w) in (None, done) for w in EVALS
    )


def from_record(run: Run) -> bool:
    return not holds_run(run) and record_finished(run)


def results_dir(run: Run) -> Path:
    """Where the run's results are read: its record when it counts as finished there, else the run directory."""
    return Path(run.record) if from_record(run) else Path(run.dir)


def run_state(run: Run) -> RunState:
    if from_record(run):
        return RunState(run.epochs, run.epochs, (True, True), source="record")
    rows = progress_rows(run.dir)
    done = int(rows[-1]["epoch"]) if rows else 0
    lost = _epochs_in(Path(run.record)) if run.record and not holds_run(run) else 0
    return RunState(
        done, run.epochs, tuple(bool(done) and evaluated_at(run.dir, w) == done for w in EVALS), record_epochs=lost
    )


def _predictor_name(path) -> str | None:
    """A predictor by its folder (`predictors/<hash>/predictor`): the hash of its recipe and env.
    A record's paths are of the machine that made it."""
    return Path(path).parent.name if path else None


def record_mismatch(saved: dict, run: Run) -> tuple[str, object, object] | None:
    """The first resume key whose setting in a record's config.json differs from the spec's run:
    (key, the record's, the spec's). Every key, not only those the spec sets: no trainer checks a
    record (it is never continued), so the trainer's defaults are compared here. Settings the
    spec leaves to the machine (precision `auto`, learner_threads 0) take what that machine chose."""
    from kaoffline.rl import config

    # what a record made before a resume key existed ran with (its config.json lacks the key)
    before = config.RESUME_DEFAULTS
    for k in config.RESUME_KEYS:
        have, want = saved.get(k, before.get(k)), run.train.get(k)
        if (k, want) in (("precision", "auto"), ("learner_threads", 0)):
            continue
        if k == "predictor":
            have, want = _predictor_name(have), run.predictor_key
        elif k == "datasets":
            have, want = [Path(d).name for d in have or []], [Path(d).name for d in want or []]
        if have != want:
            return k, have, want
    return None


def check_record(run: Run) -> None:
    """A record this run would use (its run directory holds no run) was made with the spec's
    settings: one line naming the file and the first setting that differs, before anything runs.
    Its evaluations must be of the spec's goals (env, zone, episodes)."""
    if not run.record or holds_run(run) or not Path(run.record).exists():
        return
    rec = Path(run.record)
    path = rec / "config.json"
    if not path.is_file():
        raise SpecError(
            f"{rec}: a record without config.json; expected config.json, progress.csv and "
            "eval-{best,last}/eval.json (as `scripts/grid.sh export` writes them)"
        )
    try:
        saved = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise SpecError(f"{path}: unreadable ({e}); expected the trainer's config.json") from None
    diff = record_mismatch(saved, run)
    if diff:
        key, have, want = diff
        raise SpecError(
            f"{path}: the record of {run.id} was trained with {key}={json.dumps(have)}, the spec asks for "
            f"{key}={json.dumps(want)}; not mixed into this grid (point the spec's `records` elsewhere, "
            "or ask for that setting)"
        )
    done = _epochs_in(rec)
    if done > run.epochs:
        raise SpecError(
            f"{rec / 'progress.csv'}: the record of {run.id} has trained {done} epochs, more than the "
            f"{run.epochs} asked; ask for {done} (--epochs), or point the spec's `records` elsewhere"
        )
    for which in EVALS:
        try:
            ev = read_eval(rec, which)
        except (OSError, json.JSONDecodeError) as e:
            raise SpecError(f"{eval_dir(rec, which) / 'eval.json'}: unreadable ({e})") from None
        if ev is None:
            continue
        for key, want in (("env_id", run.env), ("zone", run.zone), ("n_episodes", run.eval_episodes)):
            if ev.get(key) != want:
                raise SpecError(
                    f"{eval_dir(rec, which) / 'eval.json'}: the record of {run.id} was evaluated with "
                    f"{key}={json.dumps(ev.get(key))}, the spec asks for {json.dumps(want)}; not mixed "
                    "into this grid"
                )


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
        raise SpecError(
            f"{path}: this run directory holds a run with {key}={json.dumps(saved.get(key))}, the spec "
            f"asks for {key}={json.dumps(run.train.get(key))}; choose another --out (or the spec it was run with)"
        )
    done = run_state(run).epochs_done
    if done > run.epochs:  # the report would show its numbers under the smaller budget
        raise SpecError(
            f"{Path(run.dir) / 'progress.csv'}: {run.id} has trained {done} epochs, more than the {run.epochs} "
            f"asked; ask for {done} or more (--epochs), or use another --out"
        )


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
