"""The quickstart's report: one markdown file with the pipeline's numbers and pictures.

    ka report --run none=out/runs/none --run ca1=out/runs/ca1 --eval none=out/eval/none \
        --eval ca1=out/eval/ca1 --dataset out/push-ca1 --out out/report
"""

from __future__ import annotations

import shutil
from pathlib import Path

from kaoffline.data.schema import DataError
from kaoffline.data.validate import read_eval_summary, read_json
from kaoffline.plotting import pyplot
from kaoffline.rl.progress import plot_curves, read_progress


def _progress(run: Path) -> list[dict]:
    rows = read_progress(run / "progress.csv")
    if not rows:
        raise DataError(f"{run / 'progress.csv'}: no epochs; expected a row per epoch trained")
    return rows


def write_report(
    out: str | Path, runs: dict[str, str], evals: dict[str, str], dataset: str | None = None, budget: str = ""
) -> Path:
    # every evaluation and run read (and refused, if bad) before anything is written
    summaries = {name: read_eval_summary(Path(path)) for name, path in evals.items()}
    paired = paired_lines(evals, summaries) if len(evals) > 1 else []
    histories = {name: _progress(Path(run)) for name, run in runs.items()}
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    runs_p = {k: Path(v) for k, v in runs.items()}
    lines = ["# kaoffline report", ""]
    if budget:
        lines += [f"Budget: {budget}. The numbers are what this budget gives; they are not the paper's.", ""]
    if dataset:
        from kaoffline.data.card import accuracy_phrases, dataset_counts
        from kaoffline.evaluate import figures

        ds = figures.load_annotated(dataset)
        counts = dataset_counts(Path(dataset))
        lines += [
            "## Annotated dataset",
            "",
            f"`{dataset}`: {counts['episodes']} episodes, strategy "
            f"`{ds['annotation']['strategy']}`, key actions: {counts.get('key_actions_orig', 0)} (episode goal), "
            f"{counts.get('key_actions_final', 0)} (final goal).",
        ]
        contact, _ = accuracy_phrases(ds["annotation"].get("summary", {}).get("orig", {}))
        if contact:
            lines += [f"Key actions, episode goal: {contact}."]
        keyed = figures.successful_episodes(ds)
        if len(keyed):
            plt = pyplot()
            view = figures.episode_view(ds, int(keyed[0]))
            fig, axes = plt.subplots(1, 2, figsize=(11, 4.4))
            figures.plot_tables(view, axes=axes)
            fig.tight_layout()
            fig.savefig(out / "predicted_rewards.png", dpi=100)
            plt.close(fig)
            lines += [
                "",
                f"Predicted-reward table and differential table of episode {int(keyed[0])}:",
                "",
                "![predicted rewards](predicted_rewards.png)",
            ]
        lines.append("")
    if runs_p:
        plot_curves(histories, out / "curves.png", "test success per epoch")
        lines += [
            "## Training (DDPG+HER)",
            "",
            "| run | epochs | best test success | last test success | last mean Q | wall s |",
            "| --- | --- | --- | --- | --- | --- |",
        ]
        tests = set()
        for name, run in runs_p.items():
            h = histories[name]
            cfg = read_json(run / "config.json", required={"ca": str, "her": str, "test_episodes": int, "workers": int})
            tests.add(cfg["test_episodes"] * cfg["workers"])
            lines.append(
                f"| {name} (ca={cfg['ca']}, her={cfg['her']}) | {len(h)} | {max(r['test_success_rate'] for r in h):.0%} | "
                f"{h[-1]['test_success_rate']:.0%} | {h[-1]['mean_q']:.2f} | {h[-1]['wall_time_s']:.0f} |"
            )
        lines += [
            "",
            f"Test success is over {' / '.join(map(str, sorted(tests)))} deterministic episodes per epoch.",
            "",
            "![curves](curves.png)",
            "",
        ]
    if evals:
        lines += [
            "## Evaluation of the best policies",
            "",
            "| run | episodes | success | 95% CI |",
            "| --- | --- | --- | --- |",
        ]
        for name, path in evals.items():
            e = summaries[name]
            lines.append(
                f"| {name} | {e['n_episodes']} | {e['success_rate']:.1%} | {e['ci95'][0]:.1%} - {e['ci95'][1]:.1%} |"
            )
            shutil.copy(Path(path) / "dot_maps.png", out / f"dot_maps_{name}.png")
        lines.append("")
        if paired:
            lines += paired + [""]
        lines += [f"![dot maps {name}](dot_maps_{name}.png)" for name in evals]
        lines.append("")
    report = out / "report.md"
    report.write_text("\n".join(lines))
    return report


def paired_lines(evals: dict[str, str], summaries: dict[str, dict]) -> list[str]:
    """Each pair of evaluations, paired by goal where both ran the same goals (`ka eval` with the
    same env, zone and seed): the success difference and its 95% interval (`paired_difference`);
    `summaries`: each one's eval.json, already read."""
    import numpy as np

    from kaoffline.data.validate import read_eval_episodes
    from kaoffline.evaluate.core import paired_difference

    episodes = {name: read_eval_episodes(Path(path), summaries[name]["n_episodes"]) for name, path in evals.items()}
    lines = [
        "Paired by goal (episode i of each evaluation had the same goal; only the pairs where one "
        "succeeded and the other failed tell them apart):",
        "",
        "| pair | paired episodes | only the first / only the second succeeded | difference, points [95% interval] | verdict |",
        "| --- | --- | --- | --- | --- |",
    ]
    names = list(episodes)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            ea, eb = episodes[a], episodes[b]
            if ea["goal"].shape != eb["goal"].shape or not np.array_equal(ea["goal"], eb["goal"]):
                lines.append(f"| {a} - {b} | - | - | - | not paired: evaluated on different goals |")
                continue
            sa, sb = ea["success"], eb["success"]
            d, lo, hi = (100 * v for v in paired_difference(sa, sb))
            verdict = f"{a} ahead" if lo > 0 else f"{b} ahead" if hi < 0 else "not separated"
            lines.append(
                f"| {a} - {b} | {len(sa)} | {int((sa & ~sb).sum())} / {int((sb & ~sa).sum())} | "
                f"{d:+.1f} [{lo:+.1f}, {hi:+.1f}] | {verdict} |"
            )
    return lines


def parse_named(values: list[str], flag: str) -> dict[str, str]:
    out = {}
    for v in values:
        if "=" not in v:
            raise DataError(f"{flag} {v}: expected NAME=PATH")
        name, path = v.split("=", 1)
        out[name] = path
    return out


__all__ = ["paired_lines", "parse_named", "write_report"]
