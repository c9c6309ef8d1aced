"""DDPG+HER with rewards-prediction credit assignment: the paper's Algorithm 1, fed by datasets.

    from kaoffline.rl import PolicyTrainConfig, train_policy
    summary = train_policy(PolicyTrainConfig(env_id="FetchPush-v4", out="runs/push", epochs=10))

One epoch = `cycles` x (collect `episodes_per_worker` x `workers` episodes, store them, `batches`
optimisation steps on HER (+CA) minibatches of `batch_size` x `workers`, polyak the targets),
then `test_episodes` x `workers` deterministic test episodes. Every epoch ends with a checkpoint
(`checkpoints/last`), `progress.csv` and `curves.png`; the best test success is kept in
`checkpoints/best`. Running the same command on the same run directory continues from the last
checkpoint.
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import shutil
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from kaoffline.collect.rollout import rollout_episodes
from kaoffline.credit import CreditConfig, strategy
from kaoffline.data.atomic import write_json_atomic
from kaoffline.envs import compute_reward, make_env
from kaoffline.locks import writer_lock
from kaoffline.policies.trained import TrainedPolicy
from kaoffline.rl.buffer import EpisodeBuffer, contract_to_rows
from kaoffline.rl.config import PolicyTrainConfig, TrainError
from kaoffline.rl.datasets import load_replay_dataset
from kaoffline.rl.ddpg import DDPG, DDPGConfig
from kaoffline.rl.her import relabel_probability, sample_her_transitions
from kaoffline.rl.minibatch_credit import lookup_rewards, predicted_rewards, variant_rewards
from kaoffline.rl.objectives import objective
from kaoffline.rl.progress import write_progress
from kaoffline.rl.rundir import check_resumable, last_checkpoint, restore_checkpoint, save_checkpoint


# -- the trainer --------------------------------------------------------------------------------
class Trainer:
    """Holds the state of one run; `train_policy` drives it epoch by epoch."""

    def __init__(self, cfg: PolicyTrainConfig):
        cfg.validate()
        cfg.precision = cfg.resolved_precision()  # config.json records what ran
        self.objective = objective(cfg.objective)
        self.threads_auto = cfg.learner_threads == 0  # a continued run keeps the count it started with
        cfg.learner_threads = cfg.resolved_learner_threads()
        self.cfg, self.run = cfg, Path(cfg.out)
        # the rollouts run in other processes (or between the updates): the updates may have the cores
        torch.set_num_threads(cfg.learner_threads)
        n_envs = cfg.workers * max(cfg.episodes_per_worker, cfg.test_episodes)
        self.procs = procs = cfg.rollout_processes()
        self.envs = [make_env(cfg.env_id, zone=cfg.zone) for _ in range(n_envs if procs == 1 else 1)]
        for env in self.envs:  # contact ground truth is for recorded datasets; training never reads it
            env.track_contact = bool(cfg.record)
        self.obs_dim = self.envs[0].obs_dim
        self.threshold = self.envs[0].distance_threshold
        self.reward_fn = lambda ag, g: compute_reward(ag, g, self.threshold)
        self.agent = DDPG(
            DDPGConfig(
                obs_dim=self.obs_dim,
                precision=cfg.precision,
                action_l2=cfg.action_l2,
                polyak=cfg.polyak,
                clip_return=cfg.clip_return,
            ),
            seed=cfg.seed,
        )
        # e.g. WGCSL's filter, TD3's second critic; checkpointed
        self.objective_state = self.objective.new_state(cfg, self.agent)
        # one buffer_size buffer per worker, as the reference's one per MPI process: a 4-worker
        # 200-epoch Slide run never overwrites (its size: docs/training.md)
        self.replay = EpisodeBuffer(self.obs_dim, capacity=cfg.buffer_size * cfg.workers)
        self.replay_saved, self.replay_chunks = 0, []  # episodes already in chunks on disk; the chunks committed
        self.credits = strategy(cfg.ca).credits  # False for `none`: HER's rewards, no predictor
        self.acfg = CreditConfig(
            strategy=cfg.ca,
            distribution_length=cfg.distribution_length,
            offset_length=cfg.offset_length,
            min_nominations=cfg.min_nominations,
            threshold=self.threshold,
        )
        self.predictor_sha256 = None
        self.predict_tables = self._load_predictor() if cfg.predictor else None
        self.rng = np.random.default_rng([cfg.seed, 2])
        self.relabel_p = relabel_probability(cfg.replay_k)
        self.epoch, self.env_steps, self.rollouts, self.history, self.best, self.best_epoch = 0, 0, 0, [], -1.0, 0
        self.wall = 0.0
        self.recorder = None
        self.pool = None  # started last, after everything that can refuse the run: no processes left behind
        if procs > 1:
            from kaoffline.collect.parallel import RolloutPool

            self.pool = RolloutPool(
                cfg.env_id, cfg.zone, procs, math.ceil(n_envs / procs), track_contact=bool(cfg.record)
            )

    def _load_predictor(self):
        from kaoffline.predictor import load_predictor, model_inputs

        path = Path(self.cfg.predictor)
        model = load_predictor(path)
        self.predictor_sha256 = hashlib.sha256((path / "model.safetensors").read_bytes()).hexdigest()
        if model.cfg.obs_dim != self.obs_dim:
            raise TrainError(
                f"{path / 'config.json'}: obs_dim is {model.cfg.obs_dim}, {self.cfg.env_id} observations have {self.obs_dim}"
            )
        if model.cfg.env_id and model.cfg.env_id != self.cfg.env_id:
            raise TrainError(
                f"{path / 'config.json'}: env_id is {model.cfg.env_id!r}, but this run trains on {self.cfg.env_id!r}"
            )
        return lambda s, g, a: model.predict_table(model_inputs(s, g, a))

    # -- filling the buffer -----------------------------------------------------------------------
    def store(self, episodes: dict[str, np.ndarray], rows: dict[str, np.ndarray] | None = None) -> None:
        """Store (E, T, ...) contract episodes; credit the two goal variants; update the normalisers
        from HER-relabelled samples of these episodes (the reference's `_update_normalizer`)."""
        rows = rows if rows is not None else contract_to_rows(episodes)
        if self.credits and "r_orig" not in rows:
            rows["r_orig"], rows["r_final"] = variant_rewards(episodes, self.predict_tables, self.acfg)
        self.replay.store(rows)
        n = len(rows["u"]) * rows["u"].shape[1]
        sample = sample_her_transitions(rows, n, self.rng, self.reward_fn, self.cfg.her, self.relabel_p)
        self.agent.o_norm.update(sample["o"])
        self.agent.g_norm.update(sample["g"])

    def load_datasets(self) -> None:
        cfg, need = self.cfg, None
        if self.credits and cfg.her == "final":
            need = {
                "strategy": cfg.ca,
                "distribution_length": cfg.distribution_length,
                "offset_length": cfg.offset_length,
                "min_nominations": cfg.min_nominations,
                "predictor_sha256": self.predictor_sha256,
            }
        n_episodes, n_successes = 0, 0
        for path in self.cfg.datasets:
            episodes, rows, _ = load_replay_dataset(path, self.cfg.env_id, self.obs_dim, need_annotation=need)
            n_episodes += len(rows["u"])
            n_successes += int((self.reward_fn(rows["ag"][:, 1:], rows["g"]) == 0).any(axis=1).sum())
            for start in range(0, len(rows["u"]), 1000):  # normaliser updates in rollout-sized pieces
                part = slice(start, start + 1000)
                self.store({k: v[part] for k, v in episodes.items()}, {k: v[part] for k, v in rows.items()})
        if cfg.mode == "offline" and self.credits and n_episodes and not n_successes:
            # offline no other episodes come: the strategy has no success under the episodes' own goals to credit
            raise TrainError(
                f"--ca {cfg.ca}: none of the {n_episodes} episodes of {', '.join(cfg.datasets)} reaches "
                "its goal, so there is no success to credit offline; add a dataset with successes, or use --ca none"
            )

    # -- one minibatch --------------------------------------------------------------------------
    def sample(self) -> dict[str, np.ndarray]:
        cfg = self.cfg
        episodes = self.replay.episodes()
        her, relabel_p = ("future", 1.0) if self.objective.relabel_all else (cfg.her, self.relabel_p)
        batch = sample_her_transitions(episodes, cfg.batch_size * cfg.workers, self.rng, self.reward_fn, her, relabel_p)
        batch["r_her"], batch["horizon"] = batch["r"], episodes["u"].shape[1]
        if self.credits:
            if cfg.her == "final":
                batch["r"] = lookup_rewards(batch, episodes)
            else:
                batch["r"] = predicted_rewards(batch, episodes, self.predict_tables, self.acfg, self.reward_fn)
        return batch

    # -- rollouts -------------------------------------------------------------------------------
    def collect_episodes(self, n: int, explore: bool, first_index: int, stream: int) -> list[dict]:
        d = self.agent.cfg
        tensors, config = (
            self.agent.policy_tensors(),
            {"clip_obs": d.clip_obs, "clip_norm": d.clip_norm, "max_u": d.max_u},
        )
        noise_std, random_eps = (self.cfg.noise_eps, self.cfg.random_eps) if explore else (0.0, 0.0)
        if self.pool is not None:
            return self.pool.rollout(tensors, config, self.cfg.seed + stream, first_index, n, noise_std, random_eps)
        policy = TrainedPolicy(tensors, config, noise_std=noise_std, random_eps=random_eps)
        return rollout_episodes(self.envs[:n], policy.act_batch, self.cfg.seed + stream, first_index)

    def close(self) -> None:
        if self.pool is not None:
            self.pool.close()
            self.pool = None

    # -- one epoch ------------------------------------------------------------------------------
    def run_epoch(self, on_cycle=None) -> dict:
        cfg = self.cfg
        start = time.perf_counter()
        losses, train_success, recorded, credited = [], [], [], []
        n_collect = cfg.workers * cfg.episodes_per_worker
        for cycle in range(cfg.cycles):
            if cfg.mode == "online":
                eps = self.collect_episodes(n_collect, explore=True, first_index=self.rollouts, stream=0)
                self.rollouts += len(eps)
                self.env_steps += sum(len(e["action"]) for e in eps)
                train_success += [bool(e["next.success"][-1, 0]) for e in eps]
                if self.recorder is not None:
                    recorded += eps
                self.store({k: np.stack([e[k] for e in eps]) for k in eps[0]})
            for _ in range(cfg.batches):
                batch = self.sample()
                credited.append(float(np.mean(batch["r"] != batch["r_her"])))
                losses.append(self.objective.update(self.agent, batch, cfg, cfg.workers, self.objective_state))
            self.agent.update_targets()
            self.objective.cycle_done(self.agent, self.objective_state)
            if on_cycle:
                on_cycle(cycle + 1, np.mean(train_success) if train_success else float("nan"))
        test = self.collect_episodes(
            cfg.workers * cfg.test_episodes,
            explore=False,
            first_index=self.epoch * cfg.workers * cfg.test_episodes,
            stream=1_000_003,
        )
        self.env_steps += sum(len(e["action"]) for e in test)
        o = np.concatenate([e["observation.state"] for e in test])
        g = np.concatenate([e["observation.desired_goal"] for e in test])
        self.epoch += 1
        self.wall += time.perf_counter() - start
        loss = np.asarray(losses) if losses else np.full((1, 2), np.nan)
        row = {
            "epoch": self.epoch,
            "test_success_rate": float(np.mean([e["next.success"][-1, 0] for e in test])),
            "train_success_rate": float(np.mean(train_success)) if train_success else float("nan"),
            "mean_q": float(np.mean(self.agent.q_values(o, g))),
            "actor_loss": float(loss[:, 1].mean()),
            "critic_loss": float(loss[:, 0].mean()),
            "env_steps": self.env_steps,
            "wall_time_s": round(self.wall, 2),
            "episodes_stored": self.replay.stored,
            "credited_share": float(np.mean(credited)) if credited else 0.0,
            # per epoch, not per run: a resumed run may have other processes (the CPU-hours are their sum)
            "rollout_procs": self.procs,
        }
        self.history.append(row)
        self._recorded = recorded
        return row

    # -- checkpoints (kaoffline.rl.rundir) --------------------------------------------------------
    def state_dict(self) -> dict:
        """The trainer's own state: the agent's, the counters, the best epoch, the sampler's RNG and
        the history (the replay buffer is saved beside it, in chunks, by `kaoffline.rl.rundir`)."""
        return {
            "agent": self.agent.state_dict(),
            "epoch": self.epoch,
            "env_steps": self.env_steps,
            "rollouts": self.rollouts,
            "best": self.best,
            "best_epoch": self.best_epoch,
            "wall": self.wall,
            "rng": self.rng.bit_generator.state,
            "history": self.history,
            **({"objective": self.objective_state.state_dict()} if self.objective_state is not None else {}),
        }

    def load_state_dict(self, state: dict) -> None:
        self.agent.load_state_dict(state["agent"])
        self.epoch, self.env_steps, self.rollouts = state["epoch"], state["env_steps"], state["rollouts"]
        self.best, self.best_epoch, self.wall = state["best"], state["best_epoch"], state["wall"]
        self.rng.bit_generator.state = state["rng"]
        self.history = state["history"]
        if self.objective_state is not None:
            self.objective_state.load_state_dict(state["objective"])

    def save(self) -> None:
        """Record the epoch's rollouts, then the best policy, then `last` (the commit point of a resume)."""
        save_checkpoint(self)

    def restore(self, folder: Path) -> None:
        restore_checkpoint(self, folder)

    # -- recording ------------------------------------------------------------------------------
    def open_recorder(self) -> None:
        from kaoffline.collect.sinks import open_recording, rollout_provenance

        cfg = self.cfg
        policy = {
            "spec": "ka train policy",
            "name": "ddpg-her exploration",
            "noise_std": cfg.noise_eps,
            "random_eps": cfg.random_eps,
            "run": str(self.run),
        }
        self.recorder = open_recording(
            cfg.record, rollout_provenance(cfg.env_id, cfg.zone, cfg.seed, self.envs[0], policy), self.obs_dim
        )

    def record(self, episodes: list[dict]) -> None:
        # a run interrupted after recording an epoch but before its checkpoint redoes that epoch:
        # the episodes already recorded are not written twice
        skip = max(0, self.recorder.n_episodes - (self.rollouts - len(episodes)))
        if episodes[skip:]:
            self.recorder.append(episodes[skip:])


def train_policy(cfg: PolicyTrainConfig, on_epoch=None, on_cycle=None) -> dict:
    """Train (or continue) the run in `cfg.out` up to `cfg.epochs` epochs."""
    trainer = Trainer(cfg)
    try:
        return _train(trainer, cfg, on_epoch, on_cycle)
    finally:
        trainer.close()


def _train(trainer: Trainer, cfg: PolicyTrainConfig, on_epoch, on_cycle) -> dict:
    run = trainer.run
    new_run = last_checkpoint(run) is None
    if new_run:  # a new run: its datasets are inputs, checked (in memory) before the lock and the run directory
        _check_new_run_dir(run)
        trainer.load_datasets()
    # the run directory (and --record) locked before it is read for continuing (kaoffline.locks)
    with contextlib.ExitStack() as held:
        held.enter_context(writer_lock(run, "--out"))
        if cfg.record:
            held.enter_context(writer_lock(cfg.record, "--record"))
        return _train_locked(trainer, cfg, on_epoch, on_cycle, datasets_loaded=new_run)


RUN_CPUS = "cpus.json"


def record_cpu(run: Path, from_epoch: int, kernels: str) -> None:
    """Append this machine to the run's `cpus.json` (one entry per CPU the run trained on, from the
    epoch it took over): the same seed gives the same bytes on one CPU model, not across them."""
    from kaoffline.cpu import cpu_flags, cpu_model
    from kaoffline.data.validate import read_json

    path = run / RUN_CPUS
    entries = read_json(path, list) if path.exists() else []
    here = {"cpu": cpu_model(), "flags": cpu_flags(), "kernels": kernels}
    if not entries or {k: entries[-1].get(k) for k in here} != here:
        write_json_atomic(path, [*entries, {"from_epoch": from_epoch, **here}])


def _check_new_run_dir(run: Path) -> None:
    if (
        run.exists()
        and any(p.name not in ("checkpoints",) for p in run.iterdir())
        and not (run / "config.json").exists()
    ):
        raise TrainError(f"{run}: exists and is not a `ka train policy` run directory; choose another --out")


def _train_locked(trainer: Trainer, cfg: PolicyTrainConfig, on_epoch, on_cycle, datasets_loaded: bool) -> dict:
    run = trainer.run
    last = last_checkpoint(run)  # again: the look before the lock may be stale
    if last is not None:
        if datasets_loaded:
            raise TrainError(
                f"{run}: another trainer started this run while this command loaded its datasets; "
                "run the command again to continue it"
            )
        check_resumable(run, cfg, trainer.threads_auto)
        trainer.restore(last)
        resumed = trainer.epoch
        write_progress(run, trainer.history)  # a kill between `last` and progress.csv left it an epoch short
    else:
        _check_new_run_dir(run)
        if not datasets_loaded:
            trainer.load_datasets()
        resumed = 0
    if cfg.mode == "offline" and trainer.replay.size == 0:
        raise TrainError("--mode offline: the datasets hold no episodes")
    if cfg.record:
        trainer.open_recorder()  # may refuse (a dataset of another run): before a new run directory
    if last is None:
        run.mkdir(parents=True, exist_ok=True)
        # no checkpoint to continue: whatever an attempt killed before its first one left is not this run's
        shutil.rmtree(run / "checkpoints", ignore_errors=True)
        write_json_atomic(run / "config.json", asdict(cfg))
    record_cpu(run, trainer.epoch + 1, trainer.agent.weights.actor.kernels)
    while trainer.epoch < cfg.epochs:
        row = trainer.run_epoch(on_cycle)
        trainer.save()
        if on_epoch:
            on_epoch(row)
    best = max((h["test_success_rate"] for h in trainer.history), default=None)
    return {
        "out": str(run),
        "epochs": trainer.epoch,
        "resumed_from_epoch": resumed,
        "history": trainer.history,
        "best_test_success_rate": best,
        "replay_episodes": trainer.replay.size,
    }
