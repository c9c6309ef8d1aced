"""What CA_2 credits on trained policies' own episodes: how many actions, and whether the gripper
is still touching the object when it takes them (issue 13: CA_2 lags far behind on FetchPush).

    .venv/bin/python scripts/ca2_spans.py --out results/paper/ca2_spans.md \
        push=results/paper/key_actions-push slide=results/paper/key_actions slide-far=results/paper/key_actions-far

Each argument is LABEL=FOLDER, a `scripts/learned_key_actions.py --out` folder: its `data/<run>` are
the runs' exploring episodes (with contact ground truth), `data/<run>-annotated` their annotation
with the experiment's predictor. Each `data/<run>` is annotated again with that predictor and
`ka annotate --strategy ca2` into `data/<run>-ca2` (skipped when there). Per goal variant (the
episode goal, `orig`; the hindsight final goal, `final`):

- credited episodes: episodes with at least one credited action;
- actions per credited episode: the mean length of the span k .. f-1;
- touching: the share of credited actions whose step has gripper-object contact;
- after the last contact: the share taken after the episode's last contact (the object moves, or
  rests, without the arm: what the arm does then cannot change the outcome).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from kaoffline.data import read_frames
from kaoffline.reproduce.report import md_table

VARIANTS = ("orig", "final")
KA = str(Path(__file__).resolve().parents[1] / ".venv" / "bin" / "ka")


def annotated_ca2(run: Path) -> Path:
    """data/<run> annotated with CA_2 by the predictor data/<run>-annotated was made with."""
    out = run.with_name(f"{run.name}-ca2")
    if not (out / "meta" / "kaoffline.json").is_file():
        meta = json.loads((run.with_name(f"{run.name}-annotated") / "meta" / "kaoffline.json").read_text())
        done = subprocess.run(
            [
                KA,
                "annotate",
                "--dataset",
                str(run),
                "--predictor",
                meta["annotation"]["predictor"]["path"],
                "--strategy",
                "ca2",
                "--out",
                str(out),
                "--no-progress",
            ],
            env={**os.environ, "HF_HUB_OFFLINE": "1"},
            capture_output=True,
            text=True,
        )
        if done.returncode:
            raise SystemExit(f"ka annotate failed: {done.stderr.strip()}")
    return out


def spans(root: Path) -> list[dict]:
    cols = ["complementary_info.contact", *(f"annotation.{v}.credited" for v in VARIANTS)]
    f = read_frames(root, columns=cols)
    ep = f["episode_index"]
    contact = f["complementary_info.contact"][:, 0]
    # the last contact of each episode (-1: none), broadcast to its steps
    step = f["index"] - np.searchsorted(ep, ep)
    last = np.full(ep.max() + 1, -1)
    np.maximum.at(last, ep[contact], step[contact])
    after_last = step > last[ep]
    rows = []
    for v in VARIANTS:
        credited = f[f"annotation.{v}.credited"][:, 0]
        per_ep = np.bincount(ep[credited], minlength=ep.max() + 1)
        n = int(credited.sum())
        rows.append(
            {
                "variant": v,
                "episodes": int(ep.max() + 1),
                "credited_episodes": int((per_ep > 0).sum()),
                "actions_per_credited_episode": float(per_ep[per_ep > 0].mean()) if n else float("nan"),
                "touching": float(contact[credited].mean()) if n else float("nan"),
                "after_last_contact": float(after_last[credited].mean()) if n else float("nan"),
            }
        )
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("folders", nargs="+", help="LABEL=FOLDER, a scripts/learned_key_actions.py --out folder")
    ap.add_argument("--out", required=True, help="the markdown table to write")
    args = ap.parse_args()
    rows = []
    for arg in args.folders:
        label, sep, folder = arg.partition("=")
        if not sep:
            raise SystemExit(f"{arg}: expected LABEL=FOLDER")
        for run in sorted((Path(folder) / "data").glob("*-s[0-9]*")):
            if run.is_dir() and run.name.rsplit("-s", 1)[1].isdigit():  # the collected episodes, not an annotation
                rows += [{"episodes of": f"{label}/{run.name}", **r} for r in spans(annotated_ca2(run))]
    frame = pd.DataFrame(rows)
    shown = frame.assign(
        actions_per_credited_episode=frame.actions_per_credited_episode.map("{:.1f}".format),
        touching=frame.touching.map("{:.1%}".format),
        after_last_contact=frame.after_last_contact.map("{:.1%}".format),
    )
    command = " ".join([".venv/bin/python", "scripts/ca2_spans.py", *sys.argv[1:]])
    Path(args.out).write_text(
        f"# What CA_2 credits on learned policies' episodes\n\n`{command}`\n\n"
        + md_table(list(shown.columns), shown.values.tolist())
        + "\n"
    )
    print(shown.to_string(index=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
