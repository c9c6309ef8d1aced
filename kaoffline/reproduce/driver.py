"""`ka reproduce`: the grid on Ray Tune, resumable by running the same command again.

    summary = reproduce("experiments/paper.toml", "runs/paper", only=["slide"], seeds=[0])

Order of work: check the spec, the selection, every run directory already in --out and every
record of the spec's `records` a run would use (nothing is written, Ray is not started); lock
--out; record the spec (`--out/spec.json`); copy in the predictors the records hold, build the
ones still missing (Ray tasks); run the pending runs as Tune trials; rebuild the report. Finished
runs are skipped, those finished in a record too; an interrupted run continues from its last
whole epoch because `train_policy` continues a run directory.
"""

from __future__ import annotations

import json
import logging
import os
import socket
import time
from dataclasses import asdict
from pathlib import Path

from kaoffline.data.atomic import write_json_atomic
from kaoffline.errors import KaError
from kaoffline.locks import writer_lock
from kaoffline.reproduce.predictors import check_recorded_predictor, copy_recorded_predictor
from kaoffline.reproduce.report import write_report
from kaoffline.reproduce.runs import check_record, check_resumable, run_state
from kaoffline.reproduce.spec import (
    SpecError,
    check_same_grid,
    load_spec,
    plan_runs,
    predictor_dir,
    predictor_root,
    recorded_grid,
    select,
)

ADDRESS_TIMEOUT_S = 3.0


class ReproduceError(KaError, ValueError):
    """`ka reproduce` cannot go on (a cluster that does not answer, an --out in use)."""


def reproduce(
    spec_path: str,
    out: str,
    only: list[str] | None = None,
    seeds: list[int] | None = None,
    epochs: int | None = None,
    address: str | None = None,
    report_only: bool = False,
    max_failures: int = 3,
    progress: bool = True,
) -> dict:
    spec_path = str(spec_path)
    out_path = Path(out)
    spec = load_spec(spec_path)
    selected = select(spec, spec_path, only, seeds, epochs)
    if max_failures < 0:
        raise SpecError(f"--max-failures {max_failures}: expected 0 or more")
    stored_file = out_path / "spec.json"
    stored = _read_stored(stored_file)
    records = spec.get("records")
    has_records = bool(records) and (Path(records) / "runs").is_dir()
    if report_only and stored is None and not has_records:
        raise SpecError(f"{stored_file}: missing: nothing has run in {out_path} yet, so there is nothing to report")
    if stored is not None:
        check_same_grid(stored, spec, str(stored_file), spec_path)
    # --report-only runs nothing: its targets are the ones last recorded, unless --epochs says otherwise
    asked = selected if (not report_only or epochs is not None) else {"experiments": {}}
    grid = recorded_grid(stored, spec, asked, epochs is not None)
    report_spec = {**spec, "experiments": {n: grid["experiments"][n] for n in spec["experiments"]}}
    report_runs = plan_runs(report_spec, out_path)
    for r in report_runs:  # the report reads the records: a record of another setting is refused, not shown
        check_record(r)
    if report_only:
        report = write_report(report_spec, report_runs, out_path, spec_path)
        return {"report": str(report), "runs": [r.id for r in report_runs], "ran": [], "failed": [], "refused": []}
    runs = plan_runs(selected, out_path)
    for r in runs:
        check_resumable(r)
        check_record(r)
    # the predictors the pending CA runs need that --out lacks and the records hold (the ones the
    # recorded runs were trained with): checked now, copied once --out is locked
    copies = {}
    for r in (r for r in runs if not run_state(r).finished):
        if r.predictor_key and r.predictor_key not in copies:
            e = selected["experiments"][r.experiment]
            recipe = {"datasets": e["predictor"]["datasets"], "train": e["predictor"]["train"]}
            copies[r.predictor_key] = check_recorded_predictor(records, r.predictor_key, e["env"], recipe, out_path)
    if address:
        probe_address(address)

    with writer_lock(out_path, "--out"):  # the first write: a second `ka reproduce` on this --out is refused
        out_path.mkdir(parents=True, exist_ok=True)
        write_json_atomic(stored_file, {"spec": spec_path, **grid})
        for key, source in copies.items():
            if source is not None:
                copy_recorded_predictor(source, out_path, key)
        states = {r.id: run_state(r) for r in runs}
        pending = start_order(runs, states, selected)
        n_records = sum(s.source == "record" for s in states.values())
        if n_records and pending:
            print(
                f"ka reproduce: {n_records} runs are finished in the records of {records}: not trained again",
                flush=True,
            )
        failed, refused = [], []
        if pending:
            failed, refused = _run_grid(
                runs, pending, states, selected, out_path, address, max_failures, progress, records
            )
        report = write_report(report_spec, report_runs, out_path, spec_path)
    return {
        "report": str(report),
        "runs": [r.id for r in runs],
        "ran": [r.id for r in pending],
        "failed": failed,
        "refused": refused,
    }


def start_order(runs: list, states: dict, spec: dict) -> list:
    """The unfinished runs in the order they start: the plan's (`plan_runs`), except that a run
    part-trained in --out goes before the unstarted ones of its priority. On a machine that kept
    its checkpoints, the epochs a run holds do not wait behind runs that begin at epoch 0."""
    return sorted(
        (r for r in runs if not states[r.id].finished),
        key=lambda r: (spec["experiments"][r.experiment]["priority"], states[r.id].epochs_done == 0),
    )


def _read_stored(path: Path) -> dict | None:
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise SpecError(f"{path}: unreadable ({e}); it records the spec this --out was run with") from None


# -- Ray ----------------------------------------------------------------------------------------
def probe_address(address: str) -> None:
    """Fail fast on a cluster that does not answer: ray.init waits ~45 s on an address where
    nothing listens. A TCP connect with a short timeout catches that (and a wrong host)."""
    if address in ("auto", "local"):
        return
    hostport = address.split("://", 1)[-1]
    host, _, port = hostport.rpartition(":")
    if not host or not port.isdigit():
        raise ReproduceError(
            f"--address {address}: expected HOST:PORT (the head node's GCS port, 6379 by default), "
            "ray://HOST:10001 or auto"
        )
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=ADDRESS_TIMEOUT_S).close()
    except OSError as e:
        raise ReproduceError(
            f"--address {address}: no Ray cluster answers there within {ADDRESS_TIMEOUT_S:.0f} s ({e.strerror or e})"
        ) from None


def _quiet_ray() -> None:
    """Before Ray is imported: no usage-stats ping, no Tune loggers (the run directories hold the
    numbers), one pending trial at a time (trials start in the grid's order), and Ctrl-C reaching
    us as KeyboardInterrupt rather than Tune's own stop-and-save (our state is the run dirs)."""
    for k, v in {
        "RAY_USAGE_STATS_ENABLED": "0",
        "TUNE_DISABLE_AUTO_CALLBACK_LOGGERS": "1",
        "TUNE_MAX_PENDING_TRIALS_PG": "1",
        "TUNE_DISABLE_SIGINT_HANDLER": "1",
        "RAY_AIR_NEW_OUTPUT": "0",
    }.items():
        os.environ.setdefault(k, v)


def start_ray(address: str | None) -> int:
    """A local Ray on this machine's cores, or the cluster at `address`; returns the CPUs of the
    largest node (a trial cannot span nodes)."""
    import ray

    common = {"logging_level": logging.ERROR, "log_to_driver": False, "configure_logging": True}
    try:
        if address:
            env = {k: os.environ[k] for k in ("HF_HUB_OFFLINE", "MUJOCO_GL") if k in os.environ}
            ray.init(address=address, runtime_env={"env_vars": env}, **common)
        else:
            # "local": a new instance always, never one found in RAY_ADDRESS or left by an earlier run
            ray.init(
                address="local",
                num_cpus=len(os.sched_getaffinity(0)),
                include_dashboard=False,
                object_store_memory=256 * 2**20,
                **common,
            )
    except (ConnectionError, RuntimeError, ValueError) as e:
        raise ReproduceError(f"--address {address or 'local'}: Ray did not start ({str(e).splitlines()[0]})") from None
    for name in ("ray.tune", "ray.train", "ray.air"):  # a crashed trial is one line of ours, not Tune's traceback
        logging.getLogger(name).setLevel(logging.CRITICAL)
    if not address:
        return len(os.sched_getaffinity(0))
    cpus = [n["Resources"].get("CPU", 0) for n in ray.nodes() if n.get("Alive")]
    return max(1, int(max(cpus, default=1)))


def _run_grid(
    runs, pending, states, selected, out: Path, address, max_failures: int, progress: bool, records=None
) -> tuple[list[str], list[str]]:
    _quiet_ray()
    import ray
    from ray import tune
    from ray.tune.logger import JsonLoggerCallback

    from kaoffline.reproduce.predictors import build_predictor
    from kaoffline.reproduce.progress import GridProgress
    from kaoffline.reproduce.trial import train_run

    def say(line: str) -> None:
        print(line, flush=True)

    cores = start_ray(address)
    try:
        say(
            f"ka reproduce: {len(pending)} of {len(runs)} runs to do on {'the cluster at ' + address if address else 'this machine'} "
            f"({cores} CPUs{' on the largest node' if address else ''})"
        )
        _build_predictors(pending, selected, out, cores, say, ray, build_predictor)
        _build_datasets(pending, out, cores, say, ray, records)
        cpus = {r.id: min(r.trial_cpus or r.workers, cores) for r in pending}
        payload = {r.id: asdict(r) for r in pending}
        trainable = tune.with_resources(
            tune.with_parameters(train_run, runs=payload, cpus=cpus), lambda config: {"cpu": cpus[config["run"]]}
        )
        view = GridProgress(runs, states, {r.id for r in pending}, live=progress, max_failures=max_failures)
        tuner = tune.Tuner(
            trainable,
            param_space={"run": tune.grid_search([r.id for r in pending])},
            tune_config=tune.TuneConfig(
                trial_name_creator=lambda t: t.config["run"],
                trial_dirname_creator=lambda t: t.config["run"].replace("/", "-"),
                reuse_actors=True,
            ),  # one process start (torch, MuJoCo imports) per slot, not per run
            run_config=tune.RunConfig(
                name=time.strftime("reproduce-%Y%m%d-%H%M%S"),
                # Tune's own bookkeeping (small; never read back: the run directories are the state).
                # Under --out, so on a cluster it is on the shared path --out must be anyway. Its
                # one logger, JSON: each trial's result.json, every result with the node it ran on
                storage_path=os.path.join(os.path.abspath(out), "ray"),
                verbose=0,
                callbacks=[view, JsonLoggerCallback()],
                failure_config=tune.FailureConfig(max_failures=max_failures),
            ),
        )
        with view:
            grid = tuner.fit()
        failed = [r.config["run"] for r in grid if r.error is not None]
        # a refusal (the run directory holds another setting) ends its trial without retries
        refused = [r.config["run"] for r in grid if r.error is None and (r.metrics or {}).get("phase") == "refused"]
        return failed, refused
    finally:
        ray.shutdown()


def _build_predictors(pending, selected, out: Path, cores: int, say, ray, build_predictor) -> None:
    """Every predictor a pending CA run needs, once per recipe, as Ray tasks in parallel."""
    recipes = {}
    for r in pending:
        if r.predictor_key and r.predictor_key not in recipes:
            e = selected["experiments"][r.experiment]
            recipes[r.predictor_key] = (
                {"datasets": e["predictor"]["datasets"], "train": e["predictor"]["train"]},
                e["env"],
                e["predictor"]["name"],
            )
    todo = {k: v for k, v in recipes.items() if not (predictor_root(out, k) / "predictor").is_dir()}
    if not todo:
        return
    n = min(4, cores)
    task = ray.remote(build_predictor)
    refs = {}
    for key, (recipe, env, name) in todo.items():
        episodes = sum(d["episodes"] for d in recipe["datasets"])
        say(
            f"predictor {name} for {env} ({episodes} episodes, {recipe['train']['epochs']} epochs): "
            f"building in {predictor_root(out, key)}"
        )
        refs[key] = task.options(num_cpus=n).remote(recipe, env, str(predictor_root(out, key)), n)
    for key, ref in refs.items():
        try:
            summary = ray.get(ref)
        except ray.exceptions.RayTaskError as e:
            cause = getattr(e, "cause", None) or e
            raise ReproduceError(
                f"predictor {todo[key][2]} ({predictor_root(out, key)}): {str(cause).splitlines()[0]}"
            ) from None
        say(
            f"predictor {todo[key][2]}: {summary['out']}"
            + (f" ({summary['seconds']:.0f} s)" if summary["built"] else "")
        )


def _build_datasets(pending, out: Path, cores: int, say, ray, records=None) -> None:
    """Every dataset a pending offline run needs, collected once per recipe and annotated once per
    method (after the predictors: an annotation reads one), as Ray tasks in parallel. A collection
    the spec's records hold too is compared with the record by its frames' digest."""
    from kaoffline.reproduce.datasets import build_dataset, frames_against_record

    todo = {}
    for r in pending:
        if not r.dataset:
            continue
        key = r.dataset["key"]
        dataset, env, annotations = todo.setdefault(key, (r.dataset, r.env, {}))
        a = r.dataset["annotation"]
        if a and not Path(a["dir"]).is_dir():
            annotations[a["dir"]] = a
    todo = {k: v for k, v in todo.items() if v[2] or not (Path(v[0]["raw"]).parent / "recipe.json").is_file()}
    if not todo:
        return
    n = min(4, cores)
    task = ray.remote(build_dataset)
    refs = {}
    for key, (dataset, env, annotations) in todo.items():
        say(
            f"dataset {dataset['name']} for {env} ({dataset['recipe']['episodes']} episodes of "
            f"{Path(dataset['recipe']['policy']).name}, {len(annotations)} annotated copies): "
            f"building in {Path(dataset['raw']).parent}"
        )
        predictors = {a["predictor_key"]: str(predictor_dir(out, a["predictor_key"])) for a in annotations.values()}
        refs[key] = task.options(num_cpus=n).remote(dataset, env, list(annotations.values()), predictors, n)
    for key, ref in refs.items():
        try:
            summary = ray.get(ref)
        except ray.exceptions.RayTaskError as e:
            cause = getattr(e, "cause", None) or e
            where = Path(todo[key][0]["raw"]).parent
            raise ReproduceError(f"dataset {todo[key][0]['name']} ({where}): {str(cause).splitlines()[0]}") from None
        say(
            f"dataset {todo[key][0]['name']}: {summary['out']} ({len(summary['built'])} built, {summary['seconds']:.0f} s)"
        )
        same = frames_against_record(todo[key][0], records)
        if same is not None:
            say(
                f"dataset {todo[key][0]['name']}: its frames are "
                + ("the record's, byte for byte" if same else "NOT the record's (frames_sha256 differs)")
            )
