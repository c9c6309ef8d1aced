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
from kaoffline.annotate.decisive import SEARCH, DecisiveConfig, DecisiveError, decisive_accuracy, find_decisive
from kaoffline.credit import strategy, variant_goals_and_rewards
from kaoffline.data.convert import load_frames
from kaoffline.data.reader import dataset_fingerprint
from kaoffline.data.replayable import ReplayError, replay_data, replayable_env
from kaoffline.data.schema import DataError
from kaoffline.data.video import source_clips, video_keys
from kaoffline.data.writer import LeRobotWriter
from kaoffline.locks import writer_lock
from kaoffline.predictor import episodes_by_index, load_predictor, model_inputs

BATCH = 2000  # episodes per written file


def annotate_dataset(
    src: str, predictor: str, out: str, cfg: AnnotateConfig, decisive: DecisiveConfig | None = None, progress=None
) -> dict:
    """`decisive`: find each successful episode's decisive step by replay (implied by an oracle
    strategy); `progress(done, total)` is called as the replays go."""
    decisive = decisive or DecisiveConfig()
    cfg.validate()  # a bad setting is refused before anything is read or written
    decisive.validate()
    want_decisive = decisive.decisive or strategy(cfg.strategy).keys == "decisive"
    src_path, out_path, pred_path = Path(src), Path(out), Path(predictor)
    if out_path.exists():
        raise DataError(f"{out_path}: already exists; refusing to overwrite (choose another --out)")
    model = load_predictor(pred_path)
    frames, meta, features = load_frames(src_path)
    features = {k: v for k, v in features.items() if not k.startswith("annotation.")}  # re-annotation replaces
    ep = episodes_by_index(frames, where=str(src_path))  # checks fields, one length, two-valued rewards, NaN
    obs_dim = ep["observation.state"].shape[-1]
    if model.cfg.obs_dim != obs_dim:
        raise DataError(
            f"{pred_path / 'config.json'}: obs_dim is {model.cfg.obs_dim}, but {src_path} field "
            f"'observation.state' has size {obs_dim}"
        )
    if model.cfg.env_id and meta.get("env_id") and model.cfg.env_id != meta["env_id"]:
        raise DataError(
            f"{pred_path / 'config.json'}: env_id is {model.cfg.env_id!r}, but {src_path} was collected in {meta['env_id']!r}"
        )
    replay = _replay_data(src_path, ep, meta, features, cfg.strategy) if want_decisive else None

    # the inputs are checked: lock the output, and look again that no one made it meanwhile
    with writer_lock(out_path, "--out"):
        if out_path.exists():
            raise DataError(f"{out_path}: already exists; refusing to overwrite (choose another --out)")
        steps, decisive_stats = (
            _decisive_steps(replay, ep, cfg, decisive, progress) if replay is not None else (None, None)
        )
        columns, summary = annotate_episodes(ep, lambda s, g, a: model.predict_table(model_inputs(s, g, a)), cfg, steps)
        horizon = model.cfg.horizon
        all_features = {**features, **annotation_features(horizon, decisive=steps is not None)}
        annotation_meta = {
            **asdict(cfg),
            "horizon": horizon,
            "variants": ["orig", "final"],
            "predictor": {
                "path": str(pred_path),
                "sha256": hashlib.sha256((pred_path / "model.safetensors").read_bytes()).hexdigest(),
            },
            "source": {"path": str(src_path), "fingerprint": dataset_fingerprint(src_path)},
            "successful_episode": "at least one success reward under the variant's goal",
        }
        if steps is not None:
            # no timings here: the same inputs give the same bytes
            annotation_meta["decisive"] = {
                "continuation": decisive.continuation,
                "search": SEARCH,
                "episodes_replayed": decisive_stats["episodes_replayed"],
                "continuation_steps": decisive_stats["continuation_steps"],
                "episode": "success at the last step under the variant's goal",
            }
        n, t_len = ep["action"].shape[:2]
        videos = video_keys(features)  # kept as they are: the source's files, their packets copied
        clips = {k: source_clips(src_path, k) for k in videos}
        by_episode = {
            **{k: frames[k].reshape(n, t_len, *frames[k].shape[1:]) for k in features if k not in videos},
            **columns,
            **clips,
        }
        variant_summary = {}
        for v, s in summary.items():
            entry = {
                "successful_episodes": s["successful_episodes"],
                "key_actions": s["key_actions"],
                "successful_from_start": int((s["successful"] & s["successful_from_start"]).sum()),
            }
            # an episode whose goal holds from its first step has no success to credit: not counted
            eligible = s["successful"] & ~s["successful_from_start"]
            contact = (
                by_episode["complementary_info.contact"][..., 0] if "complementary_info.contact" in frames else None
            )
            if contact is not None:
                entry["key_action_accuracy"] = key_action_accuracy(s["detected"], contact, eligible)
            if steps is not None:
                entry["decisive_accuracy"] = decisive_accuracy(s["detected"], steps[v], contact, eligible)
            variant_summary[v] = entry
        annotation_meta["summary"] = _jsonable(variant_summary)  # the dataset card shows it
        new_meta = {**meta, "kind": "annotated", "annotation": annotation_meta}
        tmp = out_path.with_name(f".{out_path.name}.annotating")
        shutil.rmtree(tmp, ignore_errors=True)
        writer = LeRobotWriter(tmp, all_features, repo_id=f"kaoffline/{out_path.name}", meta=new_meta)
        for start in range(0, n, BATCH):
            writer.append([{k: v[e] for k, v in by_episode.items()} for e in range(start, min(start + BATCH, n))])
        tmp.rename(out_path)
        return {
            "out": str(out_path),
            "episodes": n,
            "frames": n * t_len,
            **variant_summary,
            **({"decisive": decisive_stats} if decisive_stats else {}),
        }


def _replay_data(src: Path, ep: dict[str, np.ndarray], meta: dict, features: dict, strategy_name: str):
    """The episodes `ep` (already read) as replay needs them; a one-line error when the dataset
    cannot be replayed (an MCAP recording, no simulator state, PickAndPlace)."""
    why = "--decisive" if strategy(strategy_name).keys == "predicted" else f"--strategy {strategy_name}"
    if not (src / "meta/info.json").is_file():
        raise DecisiveError(
            f"{src}: {why} replays the simulator state at reset, which MCAP recordings leave out; "
            "annotate the LeRobot dataset it was recorded beside (`ka collect --format both`)"
        )
    try:
        env = replayable_env(src, features, meta, len(ep["action"]))  # features: meta/info.json's, already read
        data = replay_data(src, meta, ep)
    except ReplayError as e:
        raise DecisiveError(f"{why}: {e}") from None
    if not env.restores_mid_episode:  # refused here, before any write
        raise DecisiveError(
            f"{src}: {why} restores the state after each step, exact only in FetchReach, FetchPush "
            f"and FetchSlide, not {data.env_id}"
        )
    return data


def _decisive_steps(data, ep: dict[str, np.ndarray], cfg: AnnotateConfig, dcfg: DecisiveConfig, progress):
    goals = variant_goals_and_rewards(ep, cfg.threshold)
    final_goal = goals["final"][0][:, 0, :].astype(np.float64)
    final_success = {"orig": data.success[:, -1], "final": goals["final"][1][:, -1] == cfg.r_s}
    return find_decisive(
        data, {"orig": None, "final": final_goal}, final_success, dcfg.continuation, dcfg.workers, progress
    )


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, np.generic):
        return x.item()
    return x
