"""policies/README.md: the zoo's table, made from each policy folder's provenance.json.

    .venv/bin/python scripts/zoo_table.py            # rewrite policies/README.md
    .venv/bin/python scripts/zoo_table.py --check    # exit 1 if it is not what the folders say

`scripts/grid.sh export` runs it after exporting the newly finished runs' policies.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
POLICIES = ROOT / "policies"
# the strategies' names as the paper writes them (the rest: the strategy's own name)
METHOD_NAMES = {"none": "none", "ca1": "CA_1", "ca2": "CA_2", "zone": "zone-adaptive"}

HEAD = """# The policy zoo

Trained DDPG+HER policies of the paper grid (`ka reproduce experiments/paper.toml`), each the best
checkpoint of one finished run, exported by `scripts/export_policy.py` with its provenance
(`provenance.json`: the run's settings, the trainer's commit, the sha256 of `policy.safetensors`,
and the run's own evaluation on the grid's 1000 goals, `ka eval --seed 0`). Safetensors and JSON
only: loading a policy runs no code. Any of them is a behaviour policy or a baseline:

    ka eval --policy policies/NAME --env ENV [--zone ZONE] --episodes 1000 --out runs/eval-NAME
    ka collect --policy policies/NAME --env ENV --episodes 200 --noise-std 0.05 --out datasets/NAME

`success` is that evaluation: the share of 1000 episodes that end within 5 cm of the goal, with its
95% Wilson interval. The policies were trained on this project's CPUs, an AMX Xeon or AMD EPYCs
(the provenance records the trainer's commit, not the CPU). `precision` bf16: the hidden layers'
products in bf16, natively or in software (docs/training.md); evaluating one on another CPU can
round differently and so give slightly different episodes.

Seeds held: the runs that finished after their folders were first exported (seed 0 of most
configurations finished on an earlier machine whose run folders are gone; only
`fetchpush-ca1-200ep` was kept from them). Table made by `scripts/zoo_table.py`.

| policy | task | zone | method | seed | epochs | precision | success [95% interval] | reproduce |
| --- | --- | --- | --- | --- | --- | --- | --- | --- |
"""


def rows() -> list[str]:
    out = []
    for folder in sorted(p for p in POLICIES.iterdir() if (p / "provenance.json").is_file()):
        prov = json.loads((folder / "provenance.json").read_text())
        t, ev = prov["train_config"], prov.get("evaluation")
        success = (
            (
                f"{100 * ev['success_rate']:.1f}% [{100 * ev['ci95'][0]:.1f}, {100 * ev['ci95'][1]:.1f}] "
                f"(n = {ev['n_episodes']})"
            )
            if ev
            else "not evaluated"
        )
        method = METHOD_NAMES.get(t["ca"], t["ca"])
        run = Path(prov["source_run"])
        grid_run = f"{run.parent.name}/{run.name}"
        out.append(
            f"| `{folder.name}` | {t['env_id']} | {t['zone']} | {method} | {t['seed']} | "
            f"{prov['epoch']} of {t['epochs']} | {t['precision']} | {success} | "
            f"`ka reproduce experiments/paper.toml` (run `{grid_run}`, commit `{prov['code_commit'][:12]}`) |"
        )
    return out


def table() -> str:
    return HEAD + "\n".join(rows()) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", action="store_true")
    args = ap.parse_args()
    target = POLICIES / "README.md"
    if args.check:
        if not target.is_file() or target.read_text() != table():
            print(f"{target}: not the table of the folders' provenance; run scripts/zoo_table.py", file=sys.stderr)
            return 1
        return 0
    tmp = target.with_name(".README.md.tmp")
    tmp.write_text(table())
    tmp.replace(target)
    return 0


if __name__ == "__main__":
    sys.exit(main())
