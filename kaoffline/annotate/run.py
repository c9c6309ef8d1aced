"""`ka annotate`: read a dataset (LeRobot or MCAP), write a new annotated LeRobot dataset.

    from kaoffline.annotate import AnnotateConfig, annotate_dataset
    summary = annotate_dataset("datasets/slide", "runs/predictor", "datasets/slide-ca2", AnnotateConfig(strategy="ca2"))

The input is only read. The output is built in a temporary sibling folder and renamed into place
when complete, so an interrupted run leaves nothing half-written; a second writer of the same
output is refused while one runs (kaoffline.locks).
"""

from __future__ import annotations

import hashlib
import shutil
from dataclasses import asdict
from pathlib import Path

import numpy as np

from kaoffline.annotate.core import AnnotateConfig, annotate_episodes, annotation_features, key_action_accuracy
from kaoffline.data.convert import load_frames
from kaoffline.data.lerobot_io import LeRobotWriter, dataset_fingerprint
from kaoffline.data.schema import DataError
from kaoffline.locks import writer_lock
from kaoffline.predictor import episodes_by_index, load_predictor, model_inputs

BATCH = 2000  # episodes per written file


def annotate_dataset(src: str, predictor: str, out: str, cfg: AnnotateConfig) -> dict:
    cfg.validate()   # a bad setting is refused before anything is read or written
    src_path, out_path, pred_path = Path(src), Path(out), Path(predictor)
    if out_path.exists():
        raise DataError(f"{out_path}: already exists; refusing to overwrite (choose another --out)")
    model = load_predictor(pred_path)
    frames, meta, features = load_frames(src_path)
    features = {k: v for k, v in features.items() if not k.startswith("annotation.")}  # re-annotation replaces
    ep = episodes_by_index(frames, where=str(src_path))  # checks fields, one length, two-valued rewards, NaN
    obs_dim = ep["observation.state"].shape[-1]
    if model.cfg.obs_dim != obs_dim:
        raise DataError(f"{pred_path / 'config.json'}: obs_dim is {model.cfg.obs_dim}, but {src_path} field "
                        f"'observation.state' has size {obs_dim}")
    if model.cfg.env_id and meta.get("env_id") and model.cfg.env_id != meta["env_id"]:
        raise DataError(f"{pred_path / 'config.json'}: env_id is {model.cfg.env_id!r}, but {src_path} was collected in {meta['env_id']!r}")

    # the inputs are checked: lock the output, and look again that no one made it meanwhile
    with writer_lock(out_path, "--out"):
        if out_path.exists():
            raise DataError(f"{out_path}: already exists; refusing to overwrite (choose another --out)")
        columns, summary = annotate_episodes(ep, lambda s, g, a: model.predict_table(model_inputs(s, g, a)), cfg)
        horizon = model.cfg.horizon
        all_features = {**features, **annotation_features(horizon)}
        annotation_meta = {
            **asdict(cfg), "horizon": horizon, "variants": ["orig", "final"],
            "predictor": {"path": str(pred_path), "sha256": hashlib.sha256((pred_path / "model.safetensors").read_bytes()).hexdigest()},
            "source": {"path": str(src_path), "fingerprint": dataset_fingerprint(src_path)},
            "successful_episode": "at least one success reward under the variant's goal",
        }
        n, t_len = ep["action"].shape[:2]
        by_episode = {**{k: frames[k].reshape(n, t_len, *frames[k].shape[1:]) for k in features}, **columns}
        variant_summary = {}
        for v, s in summary.items():
            entry = {"successful_episodes": s["successful_episodes"], "key_actions": s["key_actions"],
                     "successful_from_start": int((s["successful"] & s["successful_from_start"]).sum())}
            if "complementary_info.contact" in frames:
                contact = by_episode["complementary_info.contact"][..., 0]
                # an episode whose goal holds from its first step has no success to credit: not counted
                entry["key_action_accuracy"] = key_action_accuracy(s["keys"], contact, s["successful"] & ~s["successful_from_start"])
            variant_summary[v] = entry
        annotation_meta["summary"] = _jsonable(variant_summary)   # the dataset card shows it
        new_meta = {**meta, "kind": "annotated", "annotation": annotation_meta}
        tmp = out_path.with_name(f".{out_path.name}.annotating")
        shutil.rmtree(tmp, ignore_errors=True)
        writer = LeRobotWriter(tmp, all_features, repo_id=f"kaoffline/{out_path.name}", meta=new_meta)
        for start in range(0, n, BATCH):
            writer.append([{k: v[e] for k, v in by_episode.items()} for e in range(start, min(start + BATCH, n))])
        tmp.rename(out_path)
        return {"out": str(out_path), "episodes": n, "frames": n * t_len, **variant_summary}


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, np.generic):
        return x.item()
    return x
