"""Copy a run's policy checkpoint into a small folder that can be committed or shared, with its provenance.

    .venv/bin/python scripts/export_policy.py --run ../grid/paper/push/ca1-s0 --out policies/fetchpush-ca1-200ep

Writes `<out>/policy.safetensors` and `<out>/config.json` (the checkpoint as `ka eval --policy`,
`ka collect --policy` and `TrainedPolicy` read it), `<out>/provenance.json` (the run, its
settings, the checkpoint's epoch and test success, the sha256 of the weights, and the run's own
1000-episode evaluation of that checkpoint when it has one) and `<out>/README.md` saying the same
for a person. Safetensors and JSON only: loading the folder runs no code.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from kaoffline.reproduce.export import copy_json, machine_free  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", required=True, help="a `ka train policy` run directory")
    ap.add_argument("--checkpoint", default="best", choices=("best", "last"))
    ap.add_argument("--out", required=True)
    ap.add_argument(
        "--code-commit",
        help="the commit whose trainer made the run (default: the grid's code.commit, else this checkout's HEAD)",
    )
    args = ap.parse_args()

    run, out = Path(args.run), Path(args.out)
    ckpt = run / "checkpoints" / args.checkpoint
    cfg = json.loads((ckpt / "config.json").read_text())
    train = cfg["train_config"]
    epoch = cfg["epoch"]
    progress = list(csv.DictReader((run / "progress.csv").open()))
    row = next((r for r in progress if int(float(r["epoch"])) == epoch), None)
    if row is None:
        raise SystemExit(f"{run / 'progress.csv'}: no row for epoch {epoch} (the checkpoint's); is this its run?")
    if out.exists():
        raise SystemExit(f"{out}: already exists; remove it or choose another --out")
    weights = (ckpt / "policy.safetensors").read_bytes()
    evaluation = None
    ev = run / f"eval-{args.checkpoint}" / "eval.json"
    if ev.is_file():
        e = json.loads(ev.read_text())
        evaluation = {k: e[k] for k in ("env_id", "zone", "seed", "n_episodes", "success_rate", "ci95")}
    code = run.parent.parent / "code.commit"
    provenance = {
        "source_run": str(run),
        "checkpoint": args.checkpoint,
        "epoch": epoch,
        "epochs_trained": len(progress),
        "test_success_at_epoch": float(row["test_success_rate"]),
        "test_episodes_per_epoch": train["test_episodes"] * train["workers"],
        "train_config": {
            k: train[k]
            for k in (
                "env_id",
                "zone",
                "ca",
                "her",
                "epochs",
                "workers",
                "seed",
                "cycles",
                "batches",
                "batch_size",
                "distribution_length",
                "offset_length",
                "min_nominations",
                "precision",
            )
        },
        "code_commit": args.code_commit
        or (
            code.read_text().strip()
            if code.is_file()
            else subprocess.run(
                ["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True
            ).stdout.strip()
        ),
        "sha256": hashlib.sha256(weights).hexdigest(),
        "evaluation": evaluation,
    }
    tmp = out.with_name(f".{out.name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    (tmp / "policy.safetensors").write_bytes(weights)
    copy_json(ckpt / "config.json", tmp / "config.json")  # no folder of this machine in what is committed
    (tmp / "provenance.json").write_text(json.dumps(machine_free(provenance), indent=2) + "\n")
    t = provenance["train_config"]
    lines = [
        f"# {out.name}",
        "",
        f"The `{args.checkpoint}` policy (epoch {epoch} of {len(progress)}, test success "
        f"{provenance['test_success_at_epoch']:.0%} on its {provenance['test_episodes_per_epoch']} test episodes) of "
        f"the run `{run.parent.name}/{run.name}` of `ka reproduce experiments/paper.toml`: {t['env_id']}, "
        f"`--ca {t['ca']} --her {t['her']}`, {t['workers']} worker(s), seed {t['seed']}, {t['epochs']} epochs, "
        f"trained by kaoffline at commit `{provenance['code_commit'][:12]}`.",
        "",
    ]
    if evaluation:
        lo, hi = evaluation["ci95"]
        lines += [
            f"The run's own evaluation of it: {evaluation['success_rate']:.1%} (95% CI {lo:.1%}-{hi:.1%}) on "
            f"{evaluation['n_episodes']} episodes (`ka eval`, seed {evaluation['seed']}).",
            "",
        ]
    lines += [
        "    ka eval --policy " + str(out) + f" --env {t['env_id']} --episodes 1000 --out runs/eval-{out.name}",
        "",
        f"`policy.safetensors` sha256 `{provenance['sha256']}`; everything else in `provenance.json`.",
        "",
    ]
    (tmp / "README.md").write_text("\n".join(lines))
    tmp.rename(out)
    print(f"{out}: epoch {epoch}, {len(weights)} bytes of weights")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
