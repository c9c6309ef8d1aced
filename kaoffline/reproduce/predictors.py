"""Build one predictor of the grid: collect its datasets, train it (resumable, idempotent).

--out/predictors/<key>/recipe.json      what it is built from (the key is its hash)
--out/predictors/<key>/data/<i>         the collected datasets (LeRobot v3)
--out/predictors/<key>/predictor        `ka train predictor` output, shared by every CA run
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from kaoffline.data.atomic import write_json_atomic
from kaoffline.reproduce.runs import held_lock


def collect_recipe(d: dict, env: str, out: Path, workers: int, policy: str | None = None) -> None:
    """Collect (or continue) one dataset recipe of a spec into `out`; `policy`: the recipe's policy
    resolved (a trained policy's folder), else the recipe's own."""
    from kaoffline.collect import CollectConfig, collect

    collect(
        CollectConfig(
            env_id=env,
            out=str(out),
            episodes=d["episodes"],
            policy=policy or d["policy"],
            zone=d["zone"],
            seed=d["seed"],
            # a pool only pays off past a few hundred episodes (its workers take seconds to start)
            workers=max(1, min(workers, d["episodes"] // 200)),
            noise_std=d["noise_std"],
            random_eps=d["random_eps"],
        ),
        progress=False,
    )


def build_predictor(recipe: dict, env: str, root: str, workers: int = 1) -> dict:
    """Make `root/predictor` from `recipe` unless it is there. `collect` continues a partial
    dataset by itself; `train_predictor` writes beside and renames, so `predictor/` is whole or
    absent."""
    from kaoffline.predictor.run import train_predictor
    from kaoffline.predictor.train import TrainConfig

    root_path = Path(root)
    final = root_path / "predictor"
    start = time.perf_counter()
    with held_lock(root_path.with_name(f".{root_path.name}.lock"), wait_s=3600, what="predictor build"):
        if final.is_dir():
            return {"out": str(final), "built": False, "seconds": 0.0}
        write_json_atomic(root_path / "recipe.json", {"env": env, **recipe})
        datasets = []
        for i, d in enumerate(recipe["datasets"]):
            out = root_path / "data" / str(i)
            collect_recipe(d, env, out, workers)
            datasets.append(str(out))
        t = recipe["train"]
        train_predictor(
            datasets,
            str(final),
            TrainConfig(
                horizon=t["horizon"], epochs=t["epochs"], batch_size=t["batch_size"], lr=t["lr"], seed=t["seed"]
            ),
        )
    return {"out": str(final), "built": True, "seconds": time.perf_counter() - start}


def check_recorded_predictor(records: str | None, key: str, env: str, recipe: dict, out: str | Path) -> Path | None:
    """The predictor `key` as the spec's records hold it (`records/predictors/<key>`), to copy into
    --out instead of building it again: the one the recorded runs were trained with (a rebuild on
    another CPU may round differently). None when --out has it already or the records do not.
    A recorded recipe.json other than the spec's recipe is refused with one line."""
    from kaoffline.reproduce.spec import SpecError, predictor_root

    if (predictor_root(out, key) / "predictor").is_dir() or not records:
        return None
    source = Path(records) / "predictors" / key
    if not (source / "predictor").is_dir():
        return None
    try:
        saved = json.loads((source / "recipe.json").read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise SpecError(
            f"{source / 'recipe.json'}: unreadable ({e}); expected the recipe the predictor was built from"
        ) from None
    if saved != {"env": env, **recipe}:
        raise SpecError(
            f"{source / 'recipe.json'}: a predictor of another recipe under the name {key} (the hash of "
            f"the spec's recipe for {env}); expected {json.dumps({'env': env, **recipe}, sort_keys=True)}"
        )
    return source


def copy_recorded_predictor(source: Path, out: str | Path, key: str) -> None:
    """`source` (recipe.json, predictor/) into --out/predictors/<key>, whole or not at all:
    copied beside, then renamed (a `predictor/` folder is what marks it built)."""
    import shutil

    from kaoffline.reproduce.spec import predictor_root

    root = predictor_root(out, key)
    root.mkdir(parents=True, exist_ok=True)
    tmp = root / ".predictor.copy"
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(source / "predictor", tmp)
    write_json_atomic(root / "recipe.json", json.loads((source / "recipe.json").read_text()))
    tmp.rename(root / "predictor")
