"""The live view of a grid: one row per run (epoch / N, last test success, epoch time, ETA), fed by
Tune's callbacks in the driver; `--no-progress` prints the same as plain lines."""

from __future__ import annotations

from ray import tune

from kaoffline.reproduce.report import hms
from kaoffline.reproduce.runs import RunState, progress_rows, results_dir
from kaoffline.reproduce.spec import Run


def _duration(seconds: float) -> str:
    if seconds != seconds:  # NaN: not known yet
        return "-"
    return f"{seconds:.1f} s" if seconds < 60 else hms(seconds)


def recent_epoch_s(epoch0: int, wall0: float, epoch: int, wall_s: float) -> float:
    """Seconds an epoch since the last result seen (epoch0, wall0; the run's wall time is cumulative,
    checkpointed with it): the run's mean since epoch 0 would keep a slow stretch (a busy machine, an
    earlier session) in the ETA long after it ended. The mean is the fallback for a retry from an
    earlier checkpoint, which has no later result to compare with."""
    return (wall_s - wall0) / (epoch - epoch0) if epoch > epoch0 else wall_s / epoch


class GridProgress(tune.Callback):
    def __init__(self, runs: list[Run], states: dict[str, RunState], pending: set[str], live: bool, max_failures: int):
        self.runs, self.live, self.max_failures = runs, None, max_failures
        self.rows = {}
        for r in runs:
            progress = progress_rows(results_dir(r))  # a run finished in its record: the record's
            last = progress[-1] if progress else {}
            self.rows[r.id] = {
                "epoch": states[r.id].epochs_done,
                "epochs": r.epochs,
                "success": last.get("test_success_rate", float("nan")),
                "epoch_s": recent_epoch_s(0, 0.0, last["epoch"], last["wall_time_s"]) if last else float("nan"),
                "status": "waiting" if r.id in pending else states[r.id].label,
                "wall_s": last["wall_time_s"] if last else 0.0,  # at "epoch", the last one seen
            }
        self.use_live = live

    # -- display --------------------------------------------------------------------------------
    def __enter__(self):
        if self.use_live:
            from rich.live import Live

            self.live = Live(self.table(), refresh_per_second=2, transient=False)
            self.live.__enter__()
        return self

    def __exit__(self, *exc):
        if self.live is not None:
            self.live.update(self.table())
            self.live.__exit__(*exc)
            self.live = None

    def say(self, line: str) -> None:
        if self.live is not None:
            self.live.console.print(line)
        else:
            print(line, flush=True)

    def table(self):
        from rich.table import Table

        t = Table(title="ka reproduce", caption=self.counts(), expand=False)
        for col in ("run", "epoch", "test success", "epoch time", "ETA", "status"):
            t.add_column(col, justify="left" if col in ("run", "status") else "right")
        for run_id, row in self.rows.items():
            t.add_row(
                run_id,
                f"{row['epoch']}/{row['epochs']}",
                _pct(row["success"]),
                _duration(row["epoch_s"]),
                _duration(self.eta(row)),
                row["status"],
            )
        return t

    def counts(self) -> str:
        statuses = [r["status"] for r in self.rows.values()]
        return (
            f"{statuses.count('finished')} finished, {sum(s.startswith(('training', 'evaluating')) for s in statuses)} "
            f"running, {statuses.count('waiting')} waiting, {statuses.count('failed')} failed"
        )

    @staticmethod
    def eta(row: dict) -> float:
        return max(0, row["epochs"] - row["epoch"]) * row["epoch_s"] if row["status"] != "finished" else float("nan")

    def refresh(self) -> None:
        if self.live is not None:
            self.live.update(self.table())

    # -- Tune's callbacks (in the driver) -------------------------------------------------------
    def on_trial_start(self, iteration, trials, trial, **info):
        self.rows[trial.config["run"]]["status"] = "training"
        self.refresh()

    def on_trial_result(self, iteration, trials, trial, result, **info):
        run_id = trial.config["run"]
        row = self.rows[run_id]
        phase = result.get("phase")
        if phase == "train":
            row.update(
                epoch=int(result["epoch"]),
                success=result["test_success_rate"],
                epoch_s=recent_epoch_s(row["epoch"], row["wall_s"], int(result["epoch"]), result["wall_time_s"]),
                status="training",
                wall_s=result["wall_time_s"],
            )
            if self.live is None:
                self.say(
                    f"{run_id}  epoch {row['epoch']}/{row['epochs']}  test success {_pct(row['success'])}  "
                    f"epoch {_duration(row['epoch_s'])}  ETA {_duration(self.eta(row))}"
                )
        elif phase and phase.startswith("eval-"):
            row["status"] = f"evaluating {phase.removeprefix('eval-')}"
            if self.live is None:
                self.say(f"{run_id}  evaluating checkpoints/{phase.removeprefix('eval-')}")
        elif phase == "refused":
            row["status"] = "failed"
            self.say(f"{run_id}  refused: {result.get('message')}")
        elif phase == "done":
            row["status"] = "finished"
            self.say(
                f"{run_id}  finished: best policy {_pct(result.get('best_success'))}, "
                f"last policy {_pct(result.get('last_success'))} success on its evaluation episodes"
            )
        self.refresh()

    def on_trial_recover(self, iteration, trials, trial, **info):
        run_id = trial.config["run"]
        self.rows[run_id]["status"] = f"retrying ({trial.num_failures}/{self.max_failures})"
        self.say(
            f"{run_id}  crashed ({_error_line(trial)}); retrying from its last checkpoint "
            f"({trial.num_failures} of {self.max_failures})"
        )
        self.refresh()

    def on_trial_error(self, iteration, trials, trial, **info):
        run_id = trial.config["run"]
        self.rows[run_id]["status"] = "failed"
        # the copy in Tune's storage (--out/ray) outlives Ray's temp dir
        self.say(f"{run_id}  failed ({_error_line(trial)}); the traceback: {trial.path}/error.txt")
        self.refresh()


def _pct(x) -> str:
    return "-" if x is None or x != x else f"{100 * x:.0f}%"


def _error_line(trial) -> str:
    """The last line of the trial's error.txt (the exception), read as text."""
    from pathlib import Path

    try:
        lines = [ln for ln in Path(trial.error_file).read_text().splitlines() if ln.strip()]
        return lines[-1].strip()[:200] if lines else "no message"
    except (OSError, TypeError):
        return "no message"
