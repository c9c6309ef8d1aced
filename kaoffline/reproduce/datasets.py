"""Build one offline experiment's dataset: collect it, annotate a copy per credit method (resumable,
idempotent).

--out/datasets/<key>/recipe.json        what it is collected from (the key is its hash), and its own success
--out/datasets/<key>/<key>              the collected dataset (LeRobot v3), what a `none` run trains from
--out/datasets/<key>/<key>-<method>-<h> `ka annotate` of it for one method, predictor and credit settings
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from kaoffline.data.atomic import write_json_atomic
from kaoffline.reproduce.predictors import collect_recipe
from kaoffline.reproduce.runs import held_lock


def build_dataset(
    dataset: dict, env: str, annotations: list[dict], predictors: dict[str, str], workers: int = 1
) -> dict:
    """Make the collected dataset of `dataset` (a Run's `dataset`) and each of `annotations` (its
    `annotation` entries) unless they are there. `collect` continues a partial dataset by itself;
    `annotate_dataset` writes beside and renames, so an annotated copy is whole or absent.
    `predictors`: predictor key -> its folder."""
    from kaoffline.annotate import AnnotateConfig, annotate_dataset
    from kaoffline.annotate.decisive import DecisiveConfig
    from kaoffline.data.card import dataset_counts
    from kaoffline.data.reader import frames_fingerprint

    raw = Path(dataset["raw"])
    root = raw.parent
    start = time.perf_counter()
    built = []
    with held_lock(root.with_name(f".{root.name}.lock"), wait_s=3600, what="dataset build"):
        recipe_file = root / "recipe.json"
        if not recipe_file.is_file():
            r = dataset["recipe"]
            collect_recipe(r, env, raw, workers, policy=dataset["policy"])
            counts = dataset_counts(raw)
            # written last: it marks the collection whole (and says how well the data itself does)
            write_json_atomic(
                recipe_file,
                {
                    "env": env,
                    "name": dataset["name"],
                    **r,
                    "episodes_collected": counts["episodes"],
                    "success_last_step": counts["success_last_step"],
                    "success_rate": counts["success_last_step"] / counts["episodes"],
                    # a rebuild elsewhere (a new machine) compares its frames with the record's by this
                    "frames_sha256": frames_fingerprint(raw),
                },
            )
            built.append(str(raw))
        for a in annotations:
            if Path(a["dir"]).is_dir():
                continue
            cfg = AnnotateConfig(
                strategy=a["strategy"],
                distribution_length=a["distribution_length"],
                offset_length=a["offset_length"],
                min_nominations=a["min_nominations"],
            )
            annotate_dataset(
                str(raw), predictors[a["predictor_key"]], a["dir"], cfg, DecisiveConfig(workers=max(1, workers))
            )
            built.append(a["dir"])
    return {"out": str(root), "built": built, "seconds": time.perf_counter() - start}


def _recipe_files(run_dataset: dict, records: str | None) -> tuple[Path, Path]:
    """The collected dataset's recipe.json in --out, and the one `export` copied into the spec's records."""
    return (
        Path(run_dataset["raw"]).parent / "recipe.json",
        Path(records or "/nonexistent") / "datasets" / run_dataset["key"] / "recipe.json",
    )


def data_success(run_dataset: dict, records: str | None = None) -> dict | None:
    """The collected dataset's own success (its recipe.json in --out, else in the spec's records,
    where `export` copies it), or None before it is built."""
    for f in _recipe_files(run_dataset, records):
        if f.is_file():
            return json.loads(f.read_text())
    return None


def frames_against_record(run_dataset: dict, records: str | None) -> bool | None:
    """Whether the collected frames in --out are those of the spec's record of the same recipe (by
    `frames_sha256`); None when either has no digest (a record made before it existed)."""
    mine, theirs = _recipe_files(run_dataset, records)
    if not (mine.is_file() and theirs.is_file()):
        return None
    a, b = (json.loads(f.read_text()).get("frames_sha256") for f in (mine, theirs))
    return None if a is None or b is None else a == b
