"""Key-action accuracy on trained policies' own episodes (issue: the paper's key actions come from
its agent's experience, ours had only been measured on scripted experts).

    .venv/bin/python scripts/learned_key_actions.py --grid ../grid/paper --experiment slide \
        --episodes 500 --out results/paper/key_actions

For each finished run of the experiment: collect `--episodes` episodes with its best policy under
the training exploration (0.3 uniform random actions, else N(0, 0.2) noise, clipped: the trainer's
`random_eps` / `noise_eps`), annotate them with the experiment's predictor (the one its CA runs
were trained with), and report, per goal variant, the share of successful episodes whose key action
lies within +-1 step of the last gripper-object contact, and inside the contact span; with
`--decisive` (the default) also against each episode's decisive step (`ka annotate --decisive`,
hold continuation: docs/decisive.md), exactly and within +-1. Writes
`<out>/key_actions.md` and `<out>/key_actions.csv`; the datasets go to `<out>/data` (not committed).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
KA = str(ROOT / ".venv" / "bin" / "ka")


def finished(run: Path, epochs: int) -> bool:
    progress = run / "progress.csv"
    return progress.is_file() and len(progress.read_text().strip().splitlines()) - 1 >= epochs


def experiment_predictor(experiment: Path) -> str:
    for cfg in sorted(experiment.glob("*/config.json")):
        predictor = json.loads(cfg.read_text()).get("predictor")
        if predictor:
            return predictor
    raise SystemExit(f"{experiment}: no CA run names a predictor yet; give --predictor")


def ka(*args: str) -> None:
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl"}
    done = subprocess.run([KA, *args], env=env, capture_output=True, text=True)
    if done.returncode:
        raise SystemExit(f"ka {args[0]} failed: {done.stderr.strip()}")


def markdown(frame: pd.DataFrame) -> str:
    lines = ["| " + " | ".join(frame.columns) + " |", "|" + " --- |" * len(frame.columns)]
    lines += ["| " + " | ".join(str(v) for v in row) + " |" for row in frame.itertuples(index=False)]
    return "\n".join(lines)


def _decisive_columns(s: dict) -> dict:
    d = s.get("decisive_accuracy")
    if not d:
        return {}
    return {
        "decisive_scored": d["with_key_action"],
        "on_decisive": d["exact_share"],
        "within_1_of_decisive": d["accuracy"],
        "decisive_within_1_of_last_contact": (d.get("contact") or {}).get("agreement"),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--grid",
        default=os.environ.get("KAOFFLINE_GRID", str(Path(__file__).resolve().parents[2] / "grid" / "paper")),
        help="the `ka reproduce --out` folder (default: $KAOFFLINE_GRID, else ../grid/paper beside the checkout)",
    )
    ap.add_argument("--experiment", default="slide")
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--seed", type=int, default=100, help="collection seed (not a training or evaluation seed)")
    ap.add_argument("--epochs", type=int, default=200, help="only runs with this many epochs done")
    ap.add_argument("--checkpoint", default="best", choices=("best", "last"))
    ap.add_argument("--predictor", help="default: the one the experiment's CA runs use")
    ap.add_argument("--out", default="results/paper/key_actions")
    ap.add_argument(
        "--no-decisive",
        dest="decisive",
        action="store_false",
        help="leave out the decisive steps (they replay every episode: the hindsight goal's, and the episode goal's where it succeeds)",
    )
    ap.add_argument("--workers", type=int, default=1, help="processes for collection and the replays")
    args = ap.parse_args()

    experiment = Path(args.grid) / args.experiment
    predictor = args.predictor or experiment_predictor(experiment)
    out = Path(args.out)
    rows = []
    for run in sorted(p for p in experiment.iterdir() if p.is_dir()):
        if not finished(run, args.epochs):
            print(f"{run.name}: not finished, skipped", file=sys.stderr)
            continue
        cfg = json.loads((run / "config.json").read_text())
        data, annotated = out / "data" / run.name, out / "data" / f"{run.name}-annotated"
        sidecar = out / "data" / f"{run.name}.policy.json"  # which epoch's policy made the episodes
        if not (annotated / "meta" / "kaoffline.json").is_file():
            ckpt = run / "checkpoints" / args.checkpoint
            sidecar.parent.mkdir(parents=True, exist_ok=True)
            sidecar.write_text(json.dumps({"epoch": json.loads((ckpt / "config.json").read_text())["epoch"]}))
            ka(
                "collect",
                "--env",
                cfg["env_id"],
                "--zone",
                cfg["zone"],
                "--policy",
                str(ckpt),
                "--noise-std",
                str(cfg["noise_eps"]),
                "--random-eps",
                str(cfg["random_eps"]),
                "--episodes",
                str(args.episodes),
                "--seed",
                str(args.seed),
                "--workers",
                str(args.workers),
                "--out",
                str(data),
                "--no-progress",
            )
            # the strategy does not change where the key action is; zone records every parameter
            decisive = ["--decisive", "--workers", str(args.workers), "--no-progress"] if args.decisive else []
            ka(
                "annotate",
                "--dataset",
                str(data),
                "--predictor",
                predictor,
                "--strategy",
                "zone",
                *decisive,
                "--out",
                str(annotated),
            )
        summary = json.loads((annotated / "meta" / "kaoffline.json").read_text())["annotation"]["summary"]
        method, seed = run.name.rsplit("-s", 1)
        done = len((run / "progress.csv").read_text().strip().splitlines()) - 1
        policy_epoch = json.loads(sidecar.read_text())["epoch"]
        for variant, s in summary.items():
            acc = s["key_action_accuracy"]
            rows.append(
                {
                    "method": method,
                    "seed": int(seed),
                    "epochs_done": done,
                    "policy_epoch": policy_epoch,
                    "variant": variant,
                    "episodes": args.episodes,
                    "successful": s["successful_episodes"],
                    "scored": acc["episodes"],
                    "within_1_of_last_contact": acc["accuracy"],
                    "inside_contact_span": acc["span_accuracy"],
                    **_decisive_columns(s),
                }
            )
    if not rows:
        print("no finished runs", file=sys.stderr)
        return 1
    frame = pd.DataFrame(rows)
    out.mkdir(parents=True, exist_ok=True)
    frame.to_csv(out / "key_actions.csv", index=False)
    shares = [
        c
        for c in (
            "within_1_of_last_contact",
            "inside_contact_span",
            "on_decisive",
            "within_1_of_decisive",
            "decisive_within_1_of_last_contact",
        )
        if c in frame
    ]
    table = frame.assign(**{c: frame[c].map(lambda x: "-" if pd.isna(x) else f"{x:.1%}") for c in shares})
    (out / "key_actions.md").write_text(
        f"# Key actions on the trained policies' own episodes: {args.experiment}\n\n"
        f"`{' '.join(['.venv/bin/python', 'scripts/learned_key_actions.py'] + sys.argv[1:])}`\n\n"
        f"{args.episodes} episodes per run with its `{args.checkpoint}` policy under the training exploration, "
        f"annotated with `{predictor}`. `scored`: successful episodes that were not at the goal from their first "
        f"step and touched the object (the denominator of both contact shares). `decisive_scored`: episodes that end in "
        f"success under the variant's goal and have a key action (the denominator of `on_decisive` and "
        f"`within_1_of_decisive`; decisive steps by replay with the hold continuation, docs/decisive.md).\n\n"
        + markdown(table)
        + "\n"
    )
    print(table.to_string(index=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
