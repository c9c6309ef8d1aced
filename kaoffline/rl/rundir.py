"""A run directory on disk: `config.json`, the policies in `checkpoints/{best,last}` and the
trainer state that `checkpoints/last` commits (the state's formats: `kaoffline.rl.checkpoint`).

`checkpoints/last` is the commit point of a resume: an epoch's replay chunk and best policy are
written before it, progress.csv and curves.png after it (a resume rewrites those from the state).
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

import torch

from kaoffline.data.atomic import atomic_dir
from kaoffline.data.validate import read_json
from kaoffline.policies.trained import POLICY_CONFIG, POLICY_WEIGHTS
from kaoffline.rl.checkpoint import (
    STATE_TREE,
    CheckpointError,
    load_buffer_chunks,
    load_state,
    prune_replay_chunks,
    save_replay_chunk,
    save_state,
)
from kaoffline.rl.config import PolicyTrainConfig, TrainError, resume_mismatch
from kaoffline.rl.progress import plot_curves, write_progress

if TYPE_CHECKING:
    from kaoffline.rl.ddpg import DDPG
    from kaoffline.rl.train import Trainer


def last_checkpoint(run: Path) -> Path | None:
    """`checkpoints/last`, or the whole previous one when a swap was interrupted (see `atomic_dir`)."""
    for p in (run / "checkpoints" / "last", run / "checkpoints" / ".last.old"):
        if (p / STATE_TREE).exists():
            return p
        if (p / "trainer.pt").exists():  # never unpickled: a pickle can run any code it holds
            raise TrainError(
                f"{p / 'trainer.pt'}: a checkpoint in the pickle format of kaoffline <= 0.1, which is not "
                f"loaded (loading a pickle can run code); start the run again in another --out"
            )
    return None


def write_policy(folder: Path, agent: DDPG, cfg: PolicyTrainConfig, extra: dict) -> None:
    from safetensors.numpy import save_file

    save_file(agent.policy_tensors(), str(folder / POLICY_WEIGHTS))
    d = agent.cfg
    (folder / POLICY_CONFIG).write_text(
        json.dumps(
            {
                "env_id": cfg.env_id,
                "zone": cfg.zone,
                "obs_dim": d.obs_dim,
                "goal_dim": d.goal_dim,
                "action_dim": d.action_dim,
                "hidden": d.hidden,
                "layers": d.layers,
                "max_u": d.max_u,
                "clip_obs": d.clip_obs,
                "clip_norm": d.clip_norm,
                "noise_eps": cfg.noise_eps,
                "random_eps": cfg.random_eps,
                "train_config": asdict(cfg),
                **extra,
            },
            indent=2,
        )
        + "\n"
    )


def check_resumable(run: Path, cfg: PolicyTrainConfig, threads_auto: bool) -> None:
    saved = read_json(run / "config.json")
    if threads_auto and isinstance(saved.get("learner_threads"), int) and saved["learner_threads"] > 0:
        # `--learner-threads 0` continues with the run's own count, whatever the cores here: the same bits
        cfg.learner_threads = saved["learner_threads"]
        torch.set_num_threads(cfg.learner_threads)
    now = asdict(cfg)
    key = resume_mismatch(saved, now)
    if key:
        raise TrainError(
            f"{run / 'config.json'}: this run directory holds a run with {key}={json.dumps(saved.get(key))}, "
            f"the command has {key}={json.dumps(now.get(key))}; choose another --out"
        )


def save_checkpoint(trainer: Trainer) -> None:
    """End of an epoch: record its rollouts, then the best policy, then `last` (the commit point of a resume)."""
    row = trainer.history[-1]
    if trainer.recorder is not None:
        trainer.record(trainer._recorded)
    extra = {"epoch": trainer.epoch, "test_success_rate": row["test_success_rate"]}
    if row["test_success_rate"] >= trainer.best:  # the reference's `>=`: a tie goes to the later epoch
        trainer.best, trainer.best_epoch = row["test_success_rate"], trainer.epoch
        atomic_dir(trainer.run / "checkpoints" / "best", lambda f: write_policy(f, trainer.agent, trainer.cfg, extra))
    replay = trainer.replay
    oldest = replay.stored - replay.size
    chunks = trainer.run / "checkpoints" / "replay"
    committed = save_replay_chunk(
        chunks, replay, trainer.replay_saved, trainer.replay_chunks
    )  # before `last` commits it
    state = trainer.state_dict()
    state["replay"] = {
        "size": replay.size,
        "stored": replay.stored,
        "chunks": committed,
        "future_keys": replay.data["future_keys"][replay.rows(oldest, replay.stored)],
    }

    def write_last(folder: Path) -> None:
        save_state(folder, state)
        write_policy(folder, trainer.agent, trainer.cfg, extra)

    atomic_dir(trainer.run / "checkpoints" / "last", write_last)
    trainer.replay_saved, trainer.replay_chunks = replay.stored, committed
    prune_replay_chunks(chunks, committed)
    write_progress(trainer.run, trainer.history)
    plot_curves(
        {"run": trainer.history},
        trainer.run / "curves.png",
        f"{trainer.cfg.env_id} ca={trainer.cfg.ca} her={trainer.cfg.her}",
    )


def restore_checkpoint(trainer: Trainer, folder: Path) -> None:
    """Put `trainer` back where the checkpoint in `folder` left it, replay buffer included."""
    state = load_state(folder)
    try:
        trainer.load_state_dict(state)
        replay = state["replay"]
        load_buffer_chunks(trainer.run / "checkpoints" / "replay", trainer.replay, replay, replay["future_keys"])
        trainer.replay_chunks = [[int(a), int(b)] for a, b in replay["chunks"]]
    except CheckpointError:
        raise  # a replay chunk's own one line, naming its file
    except (KeyError, TypeError, ValueError, RuntimeError) as e:
        raise CheckpointError(
            f"{folder / 'trainer.json'}: not the trainer state this version writes ({type(e).__name__}: {str(e)[:100]})"
        ) from None
    trainer.replay_saved = trainer.replay.stored
