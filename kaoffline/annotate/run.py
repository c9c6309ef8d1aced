"""`ka annotate`: read a dataset (LeRobot or MCAP), write a new annotated LeRobot dataset.

    from kaoffline.annotate import AnnotateConfig, annotate_dataset
    summary = annotate_dataset("datasets/slide", "runs/predictor", "datasets/slide-ca2", AnnotateConfig(strategy="ca2"))

The input is only read. The output is built in a temporary sibling folder and renamed into place
when complete, so an interrupted run leaves nothing half-written.
"""

from __future__ import annotations

import hashlib
import shutil
from dataclasses import asdict
from pathlib import Path

import numpy as np

from kaoffline.annotate.core import AnnotateConfig, annotate_episodes, annotation_features, key_action_accuracy
from kaoffline.data.convert import load_episodes
from kaoffline.data.lerobot_io import LeRobotWriter, dataset_fingerprint
from kaoffline.data.schema import DataError
from kaoffline.predictor import episodes_by_index, load_predictor, model_inputs

BATCH = 2000  # episodes per written file


def _stack(episodes: list[dict], where: str) -> dict[str, np.ndarray]:
    lengths = {len(e["action"]) for e in episodes}
    if len(lengths) != 1:
        raise DataError(f"{where}: episodes have different lengths {sorted(lengths)}; expected one length")
    frames = {k: np.concatenate([e[k] for e in episodes]) for k in episodes[0]}
    frames["episode_index"] = np.repeat(np.arange(len(episodes)), lengths.pop())
    return frames


def annotate_dataset(src: str, predictor: str, out: str, cfg: AnnotateConfig) -> dict:
    src_path, out_path, pred_path = Path(src), Path(out), Path(predictor)
    if out_path.exists():
        raise DataError(f"{out_path}: already exists; refusing to overwrite (choose another --out)")
    model = load_predictor(pred_path)
    episodes, meta, features = load_episodes(src_path)
    if not episodes:
        raise DataError(f"{src_path}: holds no episodes")
    features = {k: v for k, v in features.items() if not k.startswith("annotation.")}  # re-annotation replaces
    frames = _stack(episodes, str(src_path))
    ep = episodes_by_index(frames, where=str(src_path))  # checks fields, two-valued rewards, NaN
    obs_dim = ep["observation.state"].shape[-1]
    if model.cfg.obs_dim != obs_dim:
        raise DataError(f"{pred_path / 'config.json'}: obs_dim is {model.cfg.obs_dim}, but {src_path} field "
                        f"'observation.state' has size {obs_dim}")
    if model.cfg.env_id and meta.get("env_id") and model.cfg.env_id != meta["env_id"]:
        raise DataError(f"{pred_path / 'config.json'}: env_id is {model.cfg.env_id!r}, but {src_path} was collected in {meta['env_id']!r}")

    columns, summary = annotate_episodes(ep, lambda s, g, a: model.predict_table(model_inputs(s, g, a)), cfg)
    horizon = model.cfg.horizon
    all_features = {**features, **annotation_features(horizon)}
    annotation_meta = {
        **asdict(cfg), "horizon": horizon, "variants": ["orig", "final"],
        "predictor": {"path": str(pred_path), "sha256": hashlib.sha256((pred_path / "model.safetensors").read_bytes()).hexdigest()},
        "source": {"path": str(src_path), "fingerprint": dataset_fingerprint(src_path)},
        "successful_episode": "at least one success reward under the variant's goal",
    }
    new_meta = {**meta, "kind": "annotated", "annotation": annotation_meta}
    tmp = out_path.with_name(f".{out_path.name}.annotating")
    shutil.rmtree(tmp, ignore_errors=True)
    t_len = ep["action"].shape[1]
    writer = LeRobotWriter(tmp, all_features, repo_id=f"kaoffline/{out_path.name}", meta=new_meta)
    n = len(episodes)
    for start in range(0, n, BATCH):
        stop = min(start + BATCH, n)
        batch = []
        for e in range(start, stop):
            row = {k: episodes[e][k] for k in features}
            row.update({k: columns[k][e] for k in columns})
            batch.append(row)
        writer.append(batch)
    tmp.rename(out_path)
    result = {"out": str(out_path), "episodes": n, "frames": n * t_len}
    for v, s in summary.items():
        entry = {"successful_episodes": s["successful_episodes"], "key_actions": s["key_actions"],
                 "successful_from_start": int((s["successful"] & s["successful_from_start"]).sum())}
        if "complementary_info.contact" in frames:
            contact = frames["complementary_info.contact"].reshape(n, t_len)
            # an episode whose goal holds from its first step has no success to credit: not counted
            entry["key_action_accuracy"] = key_action_accuracy(s["keys"], contact, s["successful"] & ~s["successful_from_start"])
        result[v] = entry
    return result
