"""One run of the grid as a Ray Tune function trainable: train (or continue), then evaluate.

The run directory is the checkpoint: `train_policy` continues from its `checkpoints/last`, so a
trial that Tune restarts after a crash, or the next `ka reproduce` after a kill, picks up at the
last whole epoch. Tune is handed metrics only, never the replay buffer. Every result names the
Ray node that produced it (`node_id`; Tune adds `node_ip`, `hostname`, `pid`), which Tune's
`result.json` of the trial keeps (--out/ray/<invocation>/<run>/).
"""

from __future__ import annotations

from pathlib import Path

from kaoffline.data.atomic import write_json_atomic
from kaoffline.reproduce.runs import (
    EVALS,
    EVALUATED,
    eval_dir,
    evaluated_at,
    held_lock,
    lock_path,
    read_eval,
    run_state,
)
from kaoffline.reproduce.spec import Run

LOCK_WAIT_S = 120  # a trainer of a killed driver's job can take a few seconds to be stopped


def train_run(config: dict, runs: dict[str, dict], cpus: dict[str, int]) -> None:
    import ray
    from ray import tune

    from kaoffline.evaluate import evaluate_policy
    from kaoffline.rl.config import PolicyTrainConfig, TrainError
    from kaoffline.rl.progress import write_progress
    from kaoffline.rl.train import train_policy

    run = Run(**runs[config["run"]])
    node = ray.get_runtime_context().get_node_id()  # on a cluster: where each epoch was trained

    def report(metrics: dict) -> None:
        tune.report({**metrics, "node_id": node})

    with held_lock(lock_path(run), wait_s=LOCK_WAIT_S):
        if not run_state(run).trained:
            # as many rollout processes as the CPUs Tune gave the trial (the episodes are the same
            # whatever the count; rollout_procs is not a resume key)
            cfg = PolicyTrainConfig(**{**run.train, "rollout_procs": cpus[run.id]})
            try:
                summary = train_policy(
                    cfg, on_epoch=lambda row: report({**row, "phase": "train", "epochs": run.epochs})
                )
            except TrainError as e:  # the run directory holds another run: retrying cannot help
                report({"phase": "refused", "message": str(e), "epochs": run.epochs})
                return
            # a kill between the last checkpoint and its progress.csv leaves the file an epoch
            # behind; train_policy, already at the target, does not write it again
            if run_state(run).epochs_done != summary["epochs"]:
                write_progress(Path(run.dir), summary["history"])
        trained = run_state(run).epochs_done
        results = {}
        for which in EVALS:
            if evaluated_at(run.dir, which) != trained:
                report({"phase": f"eval-{which}", "epochs": run.epochs})
                evaluate_policy(
                    str(Path(run.dir) / "checkpoints" / which),
                    run.env,
                    out=str(eval_dir(run.dir, which)),
                    episodes=run.eval_episodes,
                    zone=run.zone,
                )
                write_json_atomic(
                    eval_dir(run.dir, which) / EVALUATED, {"epochs_trained": trained, "checkpoint": which}
                )
            results[f"{which}_success"] = read_eval(run.dir, which)["success_rate"]
        report({"phase": "done", "epochs": run.epochs, **results})
