"""Build one predictor of the grid: collect its datasets, train it (resumable, idempotent).

    --out/predictors/<key>/recipe.json      what it is built from (the key is its hash)
    --out/predictors/<key>/data/<i>         the collected datasets (LeRobot v3)
    --out/predictors/<key>/predictor        `ka train predictor` output, shared by every CA run
"""

from __future__ import annotations

import time
from pathlib import Path

from kaoffline.data.lerobot_io import write_json_atomic
from kaoffline.reproduce.runs import held_lock


def build_predictor(recipe: dict, env: str, root: str, workers: int = 1) -> dict:
    """Make `root/predictor` from `recipe` unless it is there. `collect` continues a partial
    dataset by itself; `train_predictor` writes beside and renames, so `predictor/` is whole or
    absent."""
    from kaoffline.collect import CollectConfig, collect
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
            # a pool only pays off past a few hundred episodes (its workers take seconds to start)
            n_workers = max(1, min(workers, d["episodes"] // 200))
            collect(CollectConfig(env_id=env, out=str(out), episodes=d["episodes"], policy=d["policy"], zone=d["zone"],
                                  seed=d["seed"], workers=n_workers, noise_std=d["noise_std"], random_eps=d["random_eps"]),
                    progress=False)
            datasets.append(str(out))
        t = recipe["train"]
        train_predictor(datasets, str(final), TrainConfig(horizon=t["horizon"], epochs=t["epochs"], batch_size=t["batch_size"],
                                                          lr=t["lr"], seed=t["seed"]))
    return {"out": str(final), "built": True, "seconds": time.perf_counter() - start}
