"""Dataset cards: `README.md` in a dataset's root, made from the data and its provenance.

`LeRobotWriter` rewrites the card after every append, so it never goes stale; `ka card DIR`
makes it again by hand. The card holds no timestamps: the same data gives the same card bytes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from kaoffline.data.reader import read_frames, read_info, read_provenance

CARD = "README.md"


def dataset_counts(root: Path) -> dict:
    """Episodes, frames and success counts (last step / any step), per goal variant for annotations."""
    info = read_info(root)
    names = set(info["features"])
    cols = [
        c
        for c in (
            "next.success",
            "annotation.orig.key_action",
            "annotation.final.key_action",
            "complementary_info.contact",
        )
        if c in names
    ]
    frames = read_frames(root, columns=cols)
    ep = frames["episode_index"]
    n = int(info["total_episodes"])
    out = {"episodes": n, "frames": int(info["total_frames"])}
    if "next.success" in frames and len(ep):
        s = frames["next.success"][:, 0].astype(bool)
        last = np.r_[ep[1:] != ep[:-1], True]
        out["success_last_step"] = int(s[last].sum())
        out["success_any_step"] = int(len(np.unique(ep[s])))
    for v in ("orig", "final"):
        key = f"annotation.{v}.key_action"
        if key in frames:
            out[f"key_actions_{v}"] = int(frames[key][:, 0].sum())
    if "complementary_info.contact" in frames:
        out["episodes_with_contact"] = int(len(np.unique(ep[frames["complementary_info.contact"][:, 0].astype(bool)])))
    return out


def _pct(k: int, n: int) -> str:
    return f"{k} ({k / n:.1%})" if n else str(k)


def accuracy_phrases(summary: dict, continuation: str | None = None) -> tuple[str | None, str | None]:
    """The key-action summary of one goal variant (`annotation.summary.<v>` in meta/kaoffline.json)
    in words, for the terminal and the card alike: (against the last contact, against the decisive
    step, found with that `continuation`); None where the annotation has no such episodes."""
    acc, dec = summary.get("key_action_accuracy"), summary.get("decisive_accuracy")
    contact = decisive = None
    if acc and acc.get("accuracy") is not None:
        contact = (
            f"of {acc['episodes']} successful episodes that touch the object, key action within "
            f"+-{acc['tolerance_steps']} step of the last contact in {acc['within_tolerance']} "
            f"({acc['accuracy']:.1%}), inside the contact span in {acc['within_contact_span']} "
            f"({acc['span_accuracy']:.1%})"
        )
    if dec and dec.get("accuracy") is not None:
        how = f"`{continuation}` continuation, " if continuation else ""
        decisive = (
            f"against the decisive step ({how}{dec['episodes']} episodes, {dec['with_key_action']} with a key "
            f"action): exactly on it {dec['exact']} ({dec['exact_share']:.1%}), within "
            f"+-{dec['tolerance_steps']} {dec['within_tolerance']} ({dec['accuracy']:.1%})"
        )
        c = dec.get("contact") or {}
        if c.get("agreement") is not None:
            decisive += (
                f"; decisive step within +-{dec['tolerance_steps']} of the last contact in "
                f"{c['decisive_within_last_contact']}/{c['episodes']} ({c['agreement']:.1%})"
            )
    return contact, decisive


def _policy(policy: dict) -> str:
    if policy.get("spec") == "mixed":  # a merge of datasets of different behaviour policies
        return "mixed: " + ", ".join(
            f"`{p.get('spec', '?')}` ({p.get('name', '?')})" if isinstance(p, dict) else f"`{p}`"
            for p in policy.get("sources", [])
        )
    return (
        f"`{policy.get('spec', '?')}` ({policy.get('name', '?')}), Gaussian noise {policy.get('noise_std', 0)}, "
        f"random-action probability {policy.get('random_eps', 0)}"
    )


def _rebuilt(rebuilt) -> str:
    """Where a provenance was rebuilt from: info.json (a LeRobot tool's output) or the merged sources."""
    if isinstance(rebuilt, str):
        return f"`{rebuilt}` (a LeRobot dataset tool's output: it drops meta/kaoffline.json)"
    return "the merged sources " + ", ".join(
        f"`{r.get('path')}` ({r.get('episodes')} episodes)" if isinstance(r, dict) else f"`{r}`" for r in rebuilt
    )


def dataset_card(root: Path, repo_id: str | None = None, strict: bool = True) -> str:
    """The card's text; `strict=False` (a writer's card of what it was just given) shows the provenance's
    values as they are, where a reader refuses those of the wrong type."""
    root = Path(root)
    info, meta = read_info(root), read_provenance(root, shown=strict)
    counts = dataset_counts(root)
    repo_id = repo_id or meta.get("repo_id") or f"kaoffline/{root.name}"
    n = counts["episodes"]
    kind = meta.get("kind", "collected")
    policy = meta.get("behaviour_policy", {})
    rebuilt = meta.get("rebuilt_from")
    lines = [
        f"# {repo_id}",
        "",
        f"A kaoffline {kind} dataset of **{meta.get('env_id', '?')}** transitions in the LeRobot v3.0 format "
        f"(one frame = one transition (s_t, g, a_t, r_t, s_t+1), {info.get('fps')} fps, sparse rewards -1 / 0).",
        "",
        "```python",
        "from lerobot.datasets.lerobot_dataset import LeRobotDataset",
        f"ds = LeRobotDataset({repo_id!r})   # or LeRobotDataset({repo_id!r}, root=PATH) for a local copy",
        "```",
        "",
        "## Contents",
        "",
        f"- env: `{meta.get('env_id', '?')}`, goal zone: `{meta.get('zone', '?' if rebuilt else 'all')}`, "
        f"distance threshold {meta.get('distance_threshold', '?')} m",
        f"- behaviour policy: {_policy(policy)}, seed {meta.get('seed', '?')}",
        f"- episodes: {n}, frames: {counts['frames']}",
    ]
    if rebuilt:
        lost = meta.get("not_carried")
        lines.append(
            f"- provenance rebuilt from {_rebuilt(rebuilt)}" + (f"; not carried: {', '.join(lost)}" if lost else "")
        )
    if "success_last_step" in counts:
        lines += [
            f"- successful at the last step: {_pct(counts['success_last_step'], n)}; "
            f"reaching the goal at some step: {_pct(counts['success_any_step'], n)}"
        ]
    if "episodes_with_contact" in counts:
        lines += [f"- episodes with gripper-object contact: {_pct(counts['episodes_with_contact'], n)}"]
    ann = meta.get("annotation")
    if ann:
        pred = ann.get("predictor", {})
        lines += [
            "",
            "## Annotation (rewards-prediction credit assignment)",
            "",
            f"- predictor: `{pred.get('path', '?')}` (sha256 `{pred.get('sha256', '?')[:16]}...`), "
            f"prediction length p = {ann.get('horizon')}",
            f"- strategy: `{ann.get('strategy')}`, distribution length D = {ann.get('distribution_length')}, "
            f"offset length O = {ann.get('offset_length') or 'auto (up to the first success)'}, "
            f"minimum nominations = {ann.get('min_nominations')}, r_s = {ann.get('r_s')}, r_f = {ann.get('r_f')}",
            f"- source dataset fingerprint: `{ann.get('source', {}).get('fingerprint', '?')[:16]}...`",
        ]
        for v in ("orig", "final"):
            s = ann.get("summary", {}).get(v)
            if not s:
                if f"key_actions_{v}" in counts:  # a merge or split of annotated datasets: counts of the data
                    lines.append(f"- goal variant `{v}`: {counts[f'key_actions_{v}']} key actions")
                continue
            line = (
                f"- goal variant `{v}`: {s['successful_episodes']} successful episodes, "
                f"{counts.get(f'key_actions_{v}', s['key_actions'])} key actions"
            )
            phrases = accuracy_phrases(s, ann.get("decisive", {}).get("continuation", "?"))
            line += "".join(f"; {phrase}" for phrase in phrases if phrase)
            lines.append(line)
    lines += ["", "## Features", "", "| feature | dtype | shape |", "| --- | --- | --- |"]
    lines += [f"| `{k}` | {v['dtype']} | {tuple(v['shape'])} |" for k, v in info["features"].items()]
    lines += ["", "Provenance (package versions, reach threshold, annotation settings): `meta/kaoffline.json`.", ""]
    return "\n".join(lines)


def write_card(root: Path, repo_id: str | None = None, strict: bool = True) -> Path:
    root = Path(root)
    path = root / CARD
    tmp = root / f".{CARD}.tmp"
    tmp.write_text(dataset_card(root, repo_id, strict))
    tmp.replace(path)
    return path
