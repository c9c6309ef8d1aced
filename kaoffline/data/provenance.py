"""Provenance that outlives LeRobot's dataset tools.

LeRobot's `merge_datasets`, `split_dataset` and `delete_episodes` write a new folder from the
data, the episode index, the task strings and `meta/info.json`'s `fps`, `robot_type` and
`features` (each feature's dict deep-copied, extra keys included); they drop `meta/kaoffline.json`,
the card and every other top-level field of info.json. So the writer also puts the provenance that
makes the frames one kaoffline dataset into info.json, on the `observation.state` feature:
`features["observation.state"]["info"]["kaoffline"]` (CARRIED, and the annotation's settings).
Merge compares every feature's dict and refuses sources that differ, so only what must agree for
the frames to be one dataset is carried; what one collection run chose (seed, behaviour policy,
goal zone, package versions, the annotation's source and summary) stays in meta/kaoffline.json.

A dataset without meta/kaoffline.json but with the carried fields reads as ours
(`provenance_from_info`, marked `"rebuilt_from": "meta/info.json"`); `kaoffline.data.rebuild.rebuild_provenance` (`ka card
DIR --from SRC ...`) restores the rest from the datasets a merge was made of.
"""

from __future__ import annotations

import json
from pathlib import Path

from kaoffline.data.layout import INFO, PROVENANCE
from kaoffline.data.schema import SIM_STATE_KEY, DataError

CARRIER = "observation.state"  # the feature whose dict carries the block (every kaoffline dataset has it)
# top-level fields of meta/kaoffline.json that every source of one dataset shares (sim_state without
# its value names: the state feature's own `names` hold them)
CARRIED = (
    "schema",
    "kind",
    "env_id",
    "env_version",
    "observation_dim",
    "episode_length",
    "distance_threshold",
    "contact",
    "sim_state",
)
# fields of one collection run, not carried: `ka card DIR --from SRC ...` takes them from the sources
PER_RUN = ("zone", "behaviour_policy", "seed", "packages", "reach_threshold")
# annotation fields of one `ka annotate` run (its input, its counts); every other one is a setting
ANNOTATION_PER_RUN = ("source", "summary")
PREDICTOR_PER_RUN = ("path",)
DECISIVE_PER_RUN = ("episodes_replayed", "continuation_steps")


def carried(meta: dict) -> dict:
    """The block info.json carries of provenance `meta`; {} where `meta` names no env."""
    if "env_id" not in meta:
        return {}
    out = {k: meta[k] for k in CARRIED if k in meta}
    if isinstance(out.get("sim_state"), dict):
        out["sim_state"] = {k: v for k, v in out["sim_state"].items() if k != "names"}
    ann = meta.get("annotation")
    if isinstance(ann, dict):
        ann = {k: v for k, v in ann.items() if k not in ANNOTATION_PER_RUN}
        for key, drop in (("predictor", PREDICTOR_PER_RUN), ("decisive", DECISIVE_PER_RUN)):
            if isinstance(ann.get(key), dict):
                ann[key] = {k: v for k, v in ann[key].items() if k not in drop}
        out["annotation"] = ann
    return out


def with_carried(features: dict[str, dict], meta: dict) -> dict[str, dict]:
    """`features` with `meta`'s carried block on CARRIER (replacing one read from a source dataset)."""
    block = carried(meta)
    spec = features.get(CARRIER)
    if spec is None:
        return features
    info = spec.get("info")
    info = {k: v for k, v in info.items() if k != "kaoffline"} if isinstance(info, dict) else {}
    if block:
        info["kaoffline"] = block
    spec = {k: v for k, v in spec.items() if k != "info"} | ({"info": info} if info else {})
    return {**features, CARRIER: spec}


def carried_block(info: dict) -> dict | None:
    """The carried block of an info.json (None where it has none)."""
    spec = info.get("features", {}).get(CARRIER)
    extra = spec.get("info") if isinstance(spec, dict) else None
    block = extra.get("kaoffline") if isinstance(extra, dict) else None
    return block if isinstance(block, dict) else None


def provenance_from_info(root: Path, info: dict) -> dict | None:
    """meta/kaoffline.json as far as info.json carries it, marked as rebuilt; None where it carries none."""
    block = carried_block(info)
    if block is None:
        return None
    meta = json.loads(json.dumps(block))  # a copy the caller may change
    features = info["features"]
    if isinstance(meta.get("sim_state"), dict) and SIM_STATE_KEY in features:
        meta["sim_state"]["names"] = features[SIM_STATE_KEY].get("names")
    if "annotation" in meta and not any(k.startswith("annotation.") for k in features):
        del meta["annotation"]  # LeRobot's remove_feature took the annotation columns out
    meta["rebuilt_from"] = INFO
    meta["not_carried"] = list(PER_RUN) + (["annotation.source", "annotation.summary"] if "annotation" in meta else [])
    return meta


def not_ours(root: Path) -> DataError:
    return DataError(
        f"{Path(root)}: a LeRobot dataset, but not a kaoffline one (no {PROVENANCE}, and {INFO} carries no "
        f"kaoffline fields); if a LeRobot tool made it from kaoffline datasets, `ka card {root} --from SOURCE ...` "
        "rebuilds the provenance from them"
    )


def _show(value) -> str:
    return json.dumps(value, sort_keys=True)[:60]


def _agree(values: list, name: str, sources: list[Path], hint: str) -> object:
    first = values[0]
    for src, v in zip(sources[1:], values[1:]):
        if v != first:
            raise DataError(
                f"field {name!r} differs between the sources ({_show(first)} in {sources[0]}, {_show(v)} in {src}); {hint}"
            )
    return first


def merged_provenance(metas: list[dict], sources: list[Path], zone: str | None = None) -> dict:
    """One provenance for the concatenation of datasets of provenance `metas`: fields they share
    taken as they are; differing seeds become the list of them, differing behaviour policies
    `"mixed"` with each source's, differing package versions the list of them; a differing zone
    needs `zone` (--zone); anything else differing is an error naming the field."""
    names = sorted({k for m in metas for k in m} - {"rebuilt_from", "not_carried", "repo_id"})
    out = {}
    for key in names:
        values = [m.get(key) for m in metas]
        if key == "seed" and len(set(map(_show, values))) > 1:
            out[key] = values
        elif key == "behaviour_policy" and len(set(map(_show, values))) > 1:
            out[key] = {"spec": "mixed", "name": "mixed", "sources": values}
        elif key == "packages":
            pkgs = sorted({p for v in values for p in (v or {})})
            out[key] = {p: sorted({(v or {}).get(p, "unknown") for v in values}) for p in pkgs}
            out[key] = {p: vs[0] if len(vs) == 1 else vs for p, vs in out[key].items()}
        elif key == "zone" and zone is not None:
            out[key] = zone
        elif key == "zone":
            out[key] = _agree(values, key, sources, "name the merged dataset's goal zone with --zone")
        elif key == "annotation":
            out[key] = _merged_annotation(values, sources)
        else:
            out[key] = _agree(values, key, sources, "one dataset holds the frames of one setup")
    return out


def _merged_annotation(anns: list, sources: list[Path]) -> dict:
    if any(a is None for a in anns):
        _agree([a is not None for a in anns], "annotation", sources, "annotate the merged dataset with `ka annotate`")
    settings = [carried({"env_id": "", "annotation": a})["annotation"] for a in anns]
    hint = "its annotation columns mix two annotations: annotate the merged collected datasets again with `ka annotate`"
    for key in sorted({k for s in settings for k in s}):
        _agree([s.get(key) for s in settings], f"annotation.{key}", sources, hint)
    out = {k: v for k, v in anns[0].items() if k not in ANNOTATION_PER_RUN}  # each source's summary: of its episodes
    out["source"] = {"merged": [a.get("source") for a in anns]}
    if isinstance(out.get("decisive"), dict):
        for k in DECISIVE_PER_RUN:
            counts = [(a.get("decisive") or {}).get(k) for a in anns]
            if all(isinstance(c, int) for c in counts):
                out["decisive"][k] = sum(counts)
    return out
