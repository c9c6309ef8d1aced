"""A grid's results as records to commit: what a later `ka reproduce` on another machine reads
instead of training again (the spec's `records`), and what its report is drawn from.

    .venv/bin/python -m kaoffline.reproduce.export --out /path/to/grid --to results/paper

    --to/report/                               --out/report, as it is (build it first: --report-only)
    --to/runs/<experiment>/<method>-s<seed>/   config.json, progress.csv,
                                               eval-{best,last}/{eval.json, episodes.npz, evaluated.json}
    --to/predictors/<hash>/                    recipe.json, predictor/ (safetensors and JSON)
    --to/datasets/<hash>/recipe.json           an offline experiment's dataset: its recipe and own success

No checkpoints (too large to commit): `--policies` lists each finished run's best checkpoint and
its zoo name (`policies/<task>-<zone>-<method>-s<seed>-<precision>`) for `scripts/export_policy.py`
(scripts/grid.sh export runs it for those not in the zoo yet). A record the grid does not hold (a
run finished on a machine that is gone) is kept; one the grid holds is replaced by the grid's.
Each part is built beside and swapped in whole; anything else under --to (other studies' results)
is left alone.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import sys
from pathlib import Path

from kaoffline.data.schema import DataError
from kaoffline.errors import KaError
from kaoffline.reproduce.runs import progress_rows

RUN_FILES = ("config.json", "progress.csv")
EVAL_FILES = ("eval.json", "episodes.npz", "evaluated.json")  # episodes.npz: the report's paired verdicts
RUN_NAME = re.compile(r"^[a-z0-9]+(-[a-z0-9]+)*-s[0-9]+$")  # none-s0, oracle-ca1-s2


class ExportError(DataError):
    """The grid folder cannot be exported."""


def machine_free(value, base: Path | None = None):
    """`value` (parsed JSON) with every absolute path made relative to `base` (default: the working
    directory, the checkout where `scripts/grid.sh export` runs): a record names no folder of the
    machine that made it."""
    base = Path.cwd() if base is None else base
    if isinstance(value, dict):
        return {k: machine_free(v, base) for k, v in value.items()}
    if isinstance(value, list):
        return [machine_free(v, base) for v in value]
    if isinstance(value, str) and value.startswith("/") and not value.startswith("//") and "\n" not in value:
        return os.path.relpath(value, base)
    return value


def copy_json(src: Path, dest: Path) -> None:
    """A JSON file copied with its absolute paths made relative (`machine_free`)."""
    dest.write_text(json.dumps(machine_free(json.loads(src.read_text())), indent=2) + "\n")


def grid_runs(out: Path) -> list[Path]:
    """The run directories of --out that have trained an epoch, for the experiments its spec.json names."""
    try:
        experiments = json.loads((out / "spec.json").read_text())["experiments"]
    except (OSError, json.JSONDecodeError, KeyError) as e:
        raise ExportError(
            f"{out / 'spec.json'}: unreadable ({e}); expected the grid folder of a `ka reproduce`"
        ) from None
    return [
        d
        for name in experiments
        if (out / name).is_dir()
        for d in sorted((out / name).iterdir())
        if RUN_NAME.match(d.name) and (d / "progress.csv").is_file()
    ]


def _copy_run(run: Path, dest: Path) -> None:
    dest.mkdir(parents=True)
    for f in RUN_FILES:
        if (run / f).is_file():
            (copy_json if f.endswith(".json") else shutil.copy2)(run / f, dest / f)
    for which in ("eval-best", "eval-last"):
        if (run / which / "eval.json").is_file():
            (dest / which).mkdir()
            for f in EVAL_FILES:
                if (run / which / f).is_file():
                    (copy_json if f.endswith(".json") else shutil.copy2)(run / which / f, dest / which / f)


def _swap(tmp: Path, final: Path) -> None:
    old = final.with_name(f".{final.name}.old")
    shutil.rmtree(old, ignore_errors=True)
    if final.exists():
        final.rename(old)
    tmp.rename(final)
    shutil.rmtree(old, ignore_errors=True)


def export_grid(out: str | Path, to: str | Path) -> dict:
    out, to = Path(out), Path(to)
    if not (out / "report" / "report.md").is_file():
        raise ExportError(f"{out / 'report'}: no report; build it first (ka reproduce SPEC --out {out} --report-only)")
    runs = grid_runs(out)  # read before anything is written
    to.mkdir(parents=True, exist_ok=True)
    tmp = {part: to / f".{part}.tmp" for part in ("report", "runs", "predictors", "datasets")}
    for t in tmp.values():
        shutil.rmtree(t, ignore_errors=True)
    shutil.copytree(out / "report", tmp["report"])
    # the records there now, then the grid's runs over them
    for part in ("runs", "predictors", "datasets"):
        if (to / part).is_dir():
            shutil.copytree(to / part, tmp[part])
        else:
            tmp[part].mkdir()
    kept = {f"{d.parent.name}/{d.name}" for d in tmp["runs"].glob("*/*") if d.is_dir()}
    exported = []
    for run in runs:
        name = f"{run.parent.name}/{run.name}"
        shutil.rmtree(tmp["runs"] / name, ignore_errors=True)
        _copy_run(run, tmp["runs"] / name)
        exported.append(name)
        kept.discard(name)
    predictors = []
    for p in sorted((out / "predictors").glob("*/predictor")) if (out / "predictors").is_dir() else []:
        dest = tmp["predictors"] / p.parent.name
        shutil.rmtree(dest, ignore_errors=True)
        dest.mkdir()
        if (p.parent / "recipe.json").is_file():
            shutil.copy2(p.parent / "recipe.json", dest / "recipe.json")
        shutil.copytree(p, dest / "predictor")
        if (p / "config.json").is_file():  # it names the datasets it was trained on, by path
            copy_json(p / "config.json", dest / "predictor" / "config.json")
        predictors.append(p.parent.name)
    # the datasets themselves are rebuilt from their recipes; the recipe says what the data scored
    for recipe in sorted((out / "datasets").glob("*/recipe.json")) if (out / "datasets").is_dir() else []:
        (tmp["datasets"] / recipe.parent.name).mkdir(exist_ok=True)
        shutil.copy2(recipe, tmp["datasets"] / recipe.parent.name / "recipe.json")
    for part, t in tmp.items():
        if part == "datasets" and not any(t.iterdir()):
            t.rmdir()  # a grid with no offline experiment writes no datasets/ folder
            continue
        _swap(t, to / part)
    return {"runs": exported, "kept": sorted(kept), "predictors": predictors}


def policy_name(config: dict) -> str:
    """The zoo name of a run's policy: task, zone, method, seed, precision (FetchSlide-v4, far,
    ca2, seed 1, bf16 -> fetchslide-far-ca2-s1-bf16): unique in the paper's grid, the fp32 control included."""
    task = config["env_id"].split("-")[0].lower()
    name = f"{task}-{config['zone']}-{config['ca']}-s{config['seed']}-{config['precision']}"
    # an offline run names its objective (and so never takes an online run's name)
    return name + (f"-offline-{config.get('objective', 'ddpg')}" if config.get("mode") == "offline" else "")


def finished_policies(out: str | Path) -> list[tuple[Path, str]]:
    """(run directory, zoo name) of every run of --out that has trained all its epochs and
    evaluated its best checkpoint at that many (evaluated.json), with the checkpoint there."""
    out = Path(out)
    found = []
    for run in grid_runs(out):
        try:
            config = json.loads((run / "config.json").read_text())
            evaluated = json.loads((run / "eval-best" / "evaluated.json").read_text())["epochs_trained"]
        except (OSError, json.JSONDecodeError, KeyError):
            continue  # not evaluated yet
        rows = progress_rows(run)
        done = int(rows[-1]["epoch"]) if rows else 0
        if done == config["epochs"] == evaluated and (run / "checkpoints" / "best" / "config.json").is_file():
            found.append((run, policy_name(config)))
    return found


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, help="the grid folder (`ka reproduce --out`)")
    ap.add_argument("--to", help="the records folder to write (the spec's `records`, e.g. results/paper)")
    ap.add_argument(
        "--policies",
        action="store_true",
        help="write nothing; print `RUN_DIR NAME` for each finished run's best policy (its zoo name)",
    )
    args = ap.parse_args(argv)
    if args.policies:
        try:
            for run, name in finished_policies(args.out):
                print(f"{run} {name}")
        except KaError as e:
            print(f"export: error: {e}", file=sys.stderr)
            return 2
        return 0
    if not args.to:
        ap.error("--to is required (or --policies)")
    try:
        summary = export_grid(args.out, args.to)
    except KaError as e:
        print(f"export: error: {e}", file=sys.stderr)
        return 2
    print(
        f"exported to {args.to}: {len(summary['runs'])} runs of the grid"
        + (f", {len(summary['kept'])} earlier records kept ({', '.join(summary['kept'])})" if summary["kept"] else "")
        + f", {len(summary['predictors'])} predictors"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
