"""Key actions against the simulator's own answer (docs/decisive.md), on FetchSlide behaviours.

    .venv/bin/python scripts/decisive_study.py --episodes 300 --out results/decisive

For each behaviour (the scripted steady-push expert, the random striker, and the trained policies'
own episodes that `scripts/learned_key_actions.py` recorded, when they exist): collect
`--episodes` episodes, annotate them with `ka annotate --decisive` under both null continuations
(hold, lift) with the paper grid's FetchSlide predictor, and report per goal variant:
- the share of key actions exactly on the decisive step and within +-1 of it;
- beside it, the contact ground truth: on the episodes that touch the object and have a key
  action, the key action within +-1 of the decisive step and within +-1 of the last contact (one
  denominator), and on all that touch it how often the decisive step is itself within +-1 of the
  last contact (do the two ground truths agree?);
- a histogram of key minus decisive step.
Writes `<out>/study.md`, `<out>/study.csv` and `<out>/histogram.png`; the datasets go to
`<out>/data/` (not committed). Reruns reuse the datasets that are already there.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
KA = str(ROOT / ".venv" / "bin" / "ka")
PREDICTOR = "results/paper/predictors/db9a9e95272b8d08/predictor"  # the grid's FetchSlide recipe (5000 random strikes)
BEHAVIOURS = {  # name: ka collect options
    "scripted expert (noise 0.1)": ["--policy", "scripted", "--noise-std", "0.1"],
    "random striker (noise 0.1)": ["--policy", "scripted-random-strike", "--noise-std", "0.1"],
}


def ka(*args: str) -> None:
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl"}
    done = subprocess.run([KA, *map(str, args)], env=env, capture_output=True, text=True)
    if done.returncode:
        raise SystemExit(f"ka {args[0]} failed: {done.stderr.strip()}")


def annotated(data: Path, predictor: str, continuation: str, workers: int) -> Path:
    done = data.with_name(f"{data.name}-annotated")  # learned_key_actions.py's, when made the same way
    if (done / "meta" / "kaoffline.json").is_file():
        ann = json.loads((done / "meta" / "kaoffline.json").read_text())["annotation"]
        sha = hashlib.sha256((Path(predictor) / "model.safetensors").read_bytes()).hexdigest()
        if (ann.get("decisive") or {}).get("continuation") == continuation and ann["predictor"]["sha256"] == sha:
            return done
    out = data.with_name(f"{data.name}-{continuation}")
    if not (out / "meta" / "kaoffline.json").is_file():
        ka(
            "annotate",
            "--dataset",
            data,
            "--predictor",
            predictor,
            "--strategy",
            "zone",
            "--decisive",
            "--continuation",
            continuation,
            "--workers",
            workers,
            "--out",
            out,
            "--no-progress",
        )
    return out


def rows_of(behaviour: str, root: Path, continuation: str) -> list[dict]:
    ann = json.loads((root / "meta" / "kaoffline.json").read_text())["annotation"]
    rows = []
    for variant, s in ann["summary"].items():
        d = s["decisive_accuracy"]
        c = d.get("contact") or {}
        rows.append(
            {
                "behaviour": behaviour,
                "continuation": continuation,
                "variant": variant,
                "successful_at_end": d["episodes"],
                "with_key_action": d["with_key_action"],
                "key_on_decisive": d["exact_share"],
                "key_within_1_of_decisive": d["accuracy"],
                "touched": c.get("episodes"),
                "touched_with_key": c.get("with_key_action"),
                "same_episodes_key_within_1_of_decisive": c.get("key_decisive_accuracy"),
                "key_within_1_of_last_contact": c.get("key_accuracy"),
                "decisive_within_1_of_last_contact": c.get("agreement"),
                "histogram": json.dumps(d["key_minus_decisive"]),
                "continuation_steps_per_episode": round(
                    ann["decisive"]["continuation_steps"] / max(1, ann["decisive"]["episodes_replayed"]), 1
                ),
            }
        )
    return rows


def histogram_png(frame: pd.DataFrame, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    hold = frame[(frame.continuation == "hold") & (frame.variant == "orig")]
    fig, axes = plt.subplots(1, len(hold), figsize=(4.2 * len(hold), 3.2), squeeze=False)
    for ax, row in zip(axes[0], hold.itertuples()):
        h = {int(k): v for k, v in json.loads(row.histogram).items()}
        if h:
            ax.bar(list(h), list(h.values()), width=0.9, color="tab:blue")
        ax.axvline(0, color="k", lw=0.8)
        ax.set_title(f"{row.behaviour}\n{row.with_key_action} episodes", fontsize=9)
        ax.set_xlabel("key action - decisive step (steps)")
    axes[0][0].set_ylabel("episodes")
    fig.suptitle("Predicted key action against the decisive step (hold, episode goal)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def pct(x) -> str:
    return "-" if x is None or pd.isna(x) else f"{x:.1%}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=300)
    ap.add_argument("--seed", type=int, default=7, help="collection seed")
    ap.add_argument("--predictor", default=PREDICTOR)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument(
        "--learned",
        default="results/paper/key_actions/data",
        help="the datasets of scripts/learned_key_actions.py (trained policies' episodes), if any",
    )
    ap.add_argument("--out", default="results/decisive")
    args = ap.parse_args()

    out = Path(args.out)
    data_dir = out / "data"
    rows = []
    for behaviour, options in BEHAVIOURS.items():
        data = data_dir / behaviour.split(" (")[0].replace(" ", "-")
        if not (data / "meta" / "info.json").is_file():
            ka(
                "collect",
                "--env",
                "FetchSlide-v4",
                *options,
                "--episodes",
                args.episodes,
                "--seed",
                args.seed,
                "--workers",
                args.workers,
                "--out",
                data,
                "--no-progress",
            )
        for continuation in ("hold", "lift"):
            rows += rows_of(behaviour, annotated(data, args.predictor, continuation, args.workers), continuation)
    learned = Path(args.learned)
    for data in sorted(learned.glob("*")) if learned.is_dir() else []:
        if data.name.endswith(("-annotated", "-hold", "-lift")) or not (data / "meta" / "info.json").is_file():
            continue
        for continuation in ("hold", "lift"):
            rows += rows_of(
                f"trained policy {data.name}", annotated(data, args.predictor, continuation, args.workers), continuation
            )
    frame = pd.DataFrame(rows)
    frame.to_csv(out / "study.csv", index=False)
    histogram_png(frame, out / "histogram.png")
    shown = frame.drop(columns=["histogram"]).copy()
    for c in (
        "key_on_decisive",
        "key_within_1_of_decisive",
        "same_episodes_key_within_1_of_decisive",
        "key_within_1_of_last_contact",
        "decisive_within_1_of_last_contact",
    ):
        shown[c] = shown[c].map(pct)
    command = " ".join([".venv/bin/python", "scripts/decisive_study.py", *sys.argv[1:]])
    lines = ["| " + " | ".join(shown.columns) + " |", "|" + " --- |" * len(shown.columns)]
    lines += ["| " + " | ".join(str(v) for v in r) + " |" for r in shown.itertuples(index=False)]
    (out / "study.md").write_text(
        "# Key actions against the decisive step: measured\n\n"
        f"`{command}`\n\n"
        f"FetchSlide-v4, {args.episodes} episodes per behaviour (collection seed {args.seed}), annotated with "
        f"`ka annotate --decisive` and the predictor `{args.predictor}`. Method: docs/decisive.md.\n\n"
        + "\n".join(lines)
        + "\n"
    )
    print(shown.to_string(index=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
