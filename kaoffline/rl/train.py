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

import csv
import hashlib
import io
import json
import math
import shutil
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from kaoffline.annotate.core import AnnotateConfig
from kaoffline.collect.rollout import rollout_episodes
from kaoffline.data.lerobot_io import write_json_atomic
from kaoffline.envs import compute_reward, make_env
from kaoffline.policies.trained import POLICY_CONFIG, POLICY_WEIGHTS, TrainedPolicy
from kaoffline.rl.datasets import load_replay_dataset
from kaoffline.rl.ddpg import DDPG, DDPGConfig
from kaoffline.rl.her import relabel_probability, sample_her_transitions
from kaoffline.rl.minibatch_credit import lookup_rewards, predicted_rewards, variant_rewards
from kaoffline.rl.checkpoint import STATE_TREE, CheckpointError, load_replay, load_state, prune_replay_chunks, save_replay_chunk, save_state
from kaoffline.rl.config import PROGRESS_COLUMNS, RESUME_KEYS, PolicyTrainConfig, TrainError
from kaoffline.rl.replay import EpisodeReplay, contract_to_rows

# -- run directory ------------------------------------------------------------------------------
def _atomic_dir(final: Path, write) -> None:
    """Write a folder as a whole: build it beside, swap it in; `final` is always whole or absent
    with `.old` whole."""
    tmp, old = final.with_name(f".{final.name}.tmp"), final.with_name(f".{final.name}.old")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    write(tmp)
    if final.exists():
        shutil.rmtree(old, ignore_errors=True)
        final.rename(old)
    tmp.rename(final)
    shutil.rmtree(old, ignore_errors=True)


def _last_checkpoint(run: Path) -> Path | None:
    """`checkpoints/last`, or the whole previous one when a swap was interrupted (see `_atomic_dir`)."""
    for p in (run / "checkpoints" / "last", run / "checkpoints" / ".last.old"):
        if (p / STATE_TREE).exists():
            return p
        if (p / "trainer.pt").exists():   # never unpickled: a pickle can run any code it holds
            raise TrainError(f"{p / 'trainer.pt'}: a checkpoint in the pickle format of kaoffline <= 0.1, which is not "
                             f"loaded (loading a pickle can run code); start the run again in another --out")
    return None


def write_policy(folder: Path, agent: DDPG, cfg: PolicyTrainConfig, extra: dict) -> None:
    from safetensors.numpy import save_file

    save_file(agent.policy_tensors(), str(folder / POLICY_WEIGHTS))
    d = agent.cfg
    (folder / POLICY_CONFIG).write_text(json.dumps({
        "env_id": cfg.env_id, "zone": cfg.zone, "obs_dim": d.obs_dim, "goal_dim": d.goal_dim, "action_dim": d.action_dim,
        "hidden": d.hidden, "layers": d.layers, "max_u": d.max_u, "clip_obs": d.clip_obs, "clip_norm": d.clip_norm,
        "noise_eps": cfg.noise_eps, "random_eps": cfg.random_eps, "train_config": asdict(cfg), **extra}, indent=2) + "\n")


def write_progress(run: Path, history: list[dict]) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=PROGRESS_COLUMNS, extrasaction="ignore")
    w.writeheader()
    w.writerows(history)
    tmp = run / ".progress.csv.tmp"
    tmp.write_text(buf.getvalue())
    tmp.replace(run / "progress.csv")


def plot_curves(histories: dict[str, list[dict]], path: Path, title: str) -> None:
    """Success and mean Q per epoch (the paper's Figs. 10-11) of one run (test and exploring train
    success) or of several runs on one plot (test success of each)."""
    from kaoffline.plotting import pyplot

    plt = pyplot()
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.6))
    for name, history in histories.items():
        epochs = [h["epoch"] for h in history]
        label = "test" if len(histories) == 1 else name
        a.plot(epochs, [h["test_success_rate"] for h in history], marker=".", label=label)
        if len(histories) == 1:
            a.plot(epochs, [h["train_success_rate"] for h in history], marker=".", alpha=0.6, label="train (exploring)")
        b.plot(epochs, [h["mean_q"] for h in history], marker=".", label=label)
    a.set(xlabel="epoch", ylabel="success rate", ylim=(-0.02, 1.02), title=title)
    a.legend()
    b.set(xlabel="epoch", ylabel="mean Q (test episodes)", title="mean Q")
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)


# -- the trainer --------------------------------------------------------------------------------
class Trainer:
    """Holds the state of one run; `train_policy` drives it epoch by epoch."""

    def __init__(self, cfg: PolicyTrainConfig):
        cfg.validate()
        cfg.precision = cfg.resolved_precision()   # config.json records what ran
        self.threads_auto = cfg.learner_threads == 0   # a continued run keeps the count it started with
        cfg.learner_threads = cfg.resolved_learner_threads()
        self.cfg, self.run = cfg, Path(cfg.out)
        # the rollouts run in other processes (or between the updates): the updates may have the cores
        torch.set_num_threads(cfg.learner_threads)
        n_envs = cfg.workers * max(cfg.episodes_per_worker, cfg.test_episodes)
        procs = cfg.rollout_processes()
        self.envs = [make_env(cfg.env_id, zone=cfg.zone) for _ in range(n_envs if procs == 1 else 1)]
        for env in self.envs:   # contact ground truth is for recorded datasets; training never reads it
            env.track_contact = bool(cfg.record)
        self.obs_dim = self.envs[0].obs_dim
        self.threshold = self.envs[0].distance_threshold
        self.reward_fn = lambda ag, g: compute_reward(ag, g, self.threshold)
        self.agent = DDPG(DDPGConfig(obs_dim=self.obs_dim, precision=cfg.precision), seed=cfg.seed)
        # one buffer_size buffer per worker, as the reference's one per MPI process: a 4-worker
        # 200-epoch Slide run (4e6 transitions) never overwrites (7,614 bytes an episode: 0.61 GB)
        self.replay = EpisodeReplay(self.obs_dim, capacity=cfg.buffer_size * cfg.workers)
        self.replay_saved, self.replay_chunks = 0, []   # episodes already in chunks on disk; the chunks committed
        self.acfg = AnnotateConfig(strategy=cfg.ca if cfg.ca != "none" else "ca1", distribution_length=cfg.distribution_length,
                                   offset_length=cfg.offset_length, min_nominations=cfg.min_nominations,
                                   threshold=self.threshold)
        self.predictor_sha256 = None
        self.predict_tables = self._load_predictor() if cfg.predictor else None
        self.rng = np.random.default_rng([cfg.seed, 2])
        self.relabel_p = relabel_probability(cfg.replay_k)
        self.epoch, self.env_steps, self.rollouts, self.history, self.best, self.best_epoch = 0, 0, 0, [], -1.0, 0
        self.wall = 0.0
        self.recorder = None
        self.pool = None   # started last, after everything that can refuse the run: no processes left behind
        if procs > 1:
            from kaoffline.collect.parallel import RolloutPool

            self.pool = RolloutPool(cfg.env_id, cfg.zone, procs, math.ceil(n_envs / procs), track_contact=bool(cfg.record))

    def _load_predictor(self):
        from kaoffline.predictor import load_predictor, model_inputs

        path = Path(self.cfg.predictor)
        model = load_predictor(path)
        self.predictor_sha256 = hashlib.sha256((path / "model.safetensors").read_bytes()).hexdigest()
        if model.cfg.obs_dim != self.obs_dim:
            raise TrainError(f"{path / 'config.json'}: obs_dim is {model.cfg.obs_dim}, {self.cfg.env_id} observations have {self.obs_dim}")
        if model.cfg.env_id and model.cfg.env_id != self.cfg.env_id:
            raise TrainError(f"{path / 'config.json'}: env_id is {model.cfg.env_id!r}, but this run trains on {self.cfg.env_id!r}")
        return lambda s, g, a: model.predict_table(model_inputs(s, g, a))

    # -- filling the buffer -----------------------------------------------------------------------
    def store(self, episodes: dict[str, np.ndarray], rows: dict[str, np.ndarray] | None = None) -> None:
        """Store (E, T, ...) contract episodes; credit the two goal variants; update the normalisers
        from HER-relabelled samples of these episodes (the reference's `_update_normalizer`)."""
        rows = rows if rows is not None else contract_to_rows(episodes)
        if self.cfg.ca != "none" and "r_orig" not in rows:
            rows["r_orig"], rows["r_final"] = variant_rewards(episodes, self.predict_tables, self.acfg)
        self.replay.store(rows)
        n = len(rows["u"]) * rows["u"].shape[1]
        sample = sample_her_transitions(rows, n, self.rng, self.reward_fn, self.cfg.her, self.relabel_p)
        self.agent.o_norm.update(sample["o"])
        self.agent.g_norm.update(sample["g"])

    def load_datasets(self) -> None:
        cfg, need = self.cfg, None
        if cfg.ca != "none" and cfg.her == "final":
            need = {"strategy": cfg.ca, "distribution_length": cfg.distribution_length, "offset_length": cfg.offset_length,
                    "min_nominations": cfg.min_nominations, "predictor_sha256": self.predictor_sha256}
        for path in self.cfg.datasets:
            episodes, rows, _ = load_replay_dataset(path, self.cfg.env_id, self.obs_dim, need_annotation=need)
            for start in range(0, len(rows["u"]), 1000):   # normaliser updates in rollout-sized pieces
                part = slice(start, start + 1000)
                self.store({k: v[part] for k, v in episodes.items()}, {k: v[part] for k, v in rows.items()})

    # -- one minibatch --------------------------------------------------------------------------
    def sample(self) -> dict[str, np.ndarray]:
        cfg = self.cfg
        episodes = self.replay.episodes()
        batch = sample_her_transitions(episodes, cfg.batch_size * cfg.workers, self.rng, self.reward_fn, cfg.her, self.relabel_p)
        batch["r_her"] = batch["r"]
        if cfg.ca != "none":
            if cfg.her == "final":
                batch["r"] = lookup_rewards(batch, episodes)
            else:
                batch["r"] = predicted_rewards(batch, episodes, self.predict_tables, self.acfg, self.reward_fn)
        return batch

    # -- rollouts -------------------------------------------------------------------------------
    def collect_episodes(self, n: int, explore: bool, first_index: int, stream: int) -> list[dict]:
        d = self.agent.cfg
        tensors, config = self.agent.policy_tensors(), {"clip_obs": d.clip_obs, "clip_norm": d.clip_norm, "max_u": d.max_u}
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
                losses.append(self.agent.update(batch, loss_scale=cfg.workers))
            self.agent.update_targets()
            if on_cycle:
                on_cycle(cycle + 1, np.mean(train_success) if train_success else float("nan"))
        test = self.collect_episodes(cfg.workers * cfg.test_episodes, explore=False, first_index=self.epoch * cfg.workers * cfg.test_episodes,
                             stream=1_000_003)
        self.env_steps += sum(len(e["action"]) for e in test)
        o = np.concatenate([e["observation.state"] for e in test])
        g = np.concatenate([e["observation.desired_goal"] for e in test])
        self.epoch += 1
        self.wall += time.perf_counter() - start
        loss = np.asarray(losses) if losses else np.full((1, 2), np.nan)
        row = {"epoch": self.epoch, "test_success_rate": float(np.mean([e["next.success"][-1, 0] for e in test])),
               "train_success_rate": float(np.mean(train_success)) if train_success else float("nan"),
               "mean_q": float(np.mean(self.agent.q_values(o, g))), "actor_loss": float(loss[:, 1].mean()),
               "critic_loss": float(loss[:, 0].mean()), "env_steps": self.env_steps, "wall_time_s": round(self.wall, 2),
               "episodes_stored": self.replay.stored, "credited_share": float(np.mean(credited)) if credited else 0.0}
        self.history.append(row)
        self._recorded = recorded
        return row

    # -- checkpoints ----------------------------------------------------------------------------
    def save(self) -> None:
        """Record the epoch's rollouts, then the best policy, then `last` (the commit point of a resume)."""
        row = self.history[-1]
        if self.recorder is not None:
            self.record(self._recorded)
        extra = {"epoch": self.epoch, "test_success_rate": row["test_success_rate"]}
        if row["test_success_rate"] >= self.best:   # the reference's `>=`: a tie goes to the later epoch
            self.best, self.best_epoch = row["test_success_rate"], self.epoch
            _atomic_dir(self.run / "checkpoints" / "best", lambda f: write_policy(f, self.agent, self.cfg, extra))
        replay = self.replay
        oldest = replay.stored - replay.size
        chunks = self.run / "checkpoints" / "replay"
        committed = save_replay_chunk(chunks, replay, self.replay_saved, self.replay_chunks)   # before `last` commits it
        state = {"agent": self.agent.state_dict(), "epoch": self.epoch, "env_steps": self.env_steps,
                 "rollouts": self.rollouts, "best": self.best, "best_epoch": self.best_epoch, "wall": self.wall,
                 "rng": self.rng.bit_generator.state, "history": self.history,
                 "replay": {"size": replay.size, "stored": replay.stored, "chunks": committed,
                            "future_keys": replay.data["future_keys"][replay.rows(oldest, replay.stored)]}}

        def write_last(folder: Path) -> None:
            save_state(folder, state)
            write_policy(folder, self.agent, self.cfg, extra)

        _atomic_dir(self.run / "checkpoints" / "last", write_last)
        self.replay_saved, self.replay_chunks = replay.stored, committed
        prune_replay_chunks(chunks, committed)
        write_progress(self.run, self.history)
        plot_curves({"run": self.history}, self.run / "curves.png", f"{self.cfg.env_id} ca={self.cfg.ca} her={self.cfg.her}")

    def restore(self, folder: Path) -> None:
        state = load_state(folder)
        try:
            self.agent.load_state_dict(state["agent"])
            self.epoch, self.env_steps, self.rollouts = state["epoch"], state["env_steps"], state["rollouts"]
            self.best, self.best_epoch, self.wall = state["best"], state["best_epoch"], state["wall"]
            self.rng.bit_generator.state = state["rng"]
            self.history = state["history"]
            replay = state["replay"]
            load_replay(self.run / "checkpoints" / "replay", self.replay, replay, replay["future_keys"])
            self.replay_chunks = [[int(a), int(b)] for a, b in replay["chunks"]]
        except (KeyError, TypeError, ValueError, RuntimeError) as e:
            raise CheckpointError(f"{folder / 'trainer.json'}: not the trainer state this version writes "
                                  f"({type(e).__name__}: {str(e)[:100]})") from None
        self.replay_saved = self.replay.stored

    # -- recording ------------------------------------------------------------------------------
    def open_recorder(self) -> None:
        from kaoffline.collect.sinks import open_recording, rollout_provenance

        cfg = self.cfg
        policy = {"spec": "ka train policy", "name": "ddpg-her exploration", "noise_std": cfg.noise_eps,
                  "random_eps": cfg.random_eps, "run": str(self.run)}
        self.recorder = open_recording(cfg.record, rollout_provenance(cfg.env_id, cfg.zone, cfg.seed, self.envs[0], policy),
                                       self.obs_dim)

    def record(self, episodes: list[dict]) -> None:
        # a run interrupted after recording an epoch but before its checkpoint redoes that epoch:
        # the episodes already recorded are not written twice
        skip = max(0, self.recorder.n_episodes - (self.rollouts - len(episodes)))
        if episodes[skip:]:
            self.recorder.append(episodes[skip:])


def _check_resumable(run: Path, cfg: PolicyTrainConfig, threads_auto: bool) -> None:
    saved = json.loads((run / "config.json").read_text())
    if threads_auto and isinstance(saved.get("learner_threads"), int) and saved["learner_threads"] > 0:
        # `--learner-threads 0` continues with the run's own count, whatever the cores here: the same bits
        cfg.learner_threads = saved["learner_threads"]
        torch.set_num_threads(cfg.learner_threads)
    for key in RESUME_KEYS:
        if saved.get(key) != asdict(cfg).get(key):
            raise TrainError(f"{run / 'config.json'}: this run directory holds a run with {key}={json.dumps(saved.get(key))}, "
                             f"the command has {key}={json.dumps(asdict(cfg).get(key))}; choose another --out")


def train_policy(cfg: PolicyTrainConfig, on_epoch=None, on_cycle=None) -> dict:
    """Train (or continue) the run in `cfg.out` up to `cfg.epochs` epochs."""
    trainer = Trainer(cfg)
    try:
        return _train(trainer, cfg, on_epoch, on_cycle)
    finally:
        trainer.close()


def _train(trainer: Trainer, cfg: PolicyTrainConfig, on_epoch, on_cycle) -> dict:
    run = trainer.run
    last = _last_checkpoint(run)
    if last is not None:
        _check_resumable(run, cfg, trainer.threads_auto)
        trainer.restore(last)
        resumed = trainer.epoch
        write_progress(run, trainer.history)   # a kill between `last` and progress.csv left it an epoch short
    else:
        if run.exists() and any(p.name not in ("checkpoints",) for p in run.iterdir()) and not (run / "config.json").exists():
            raise TrainError(f"{run}: exists and is not a `ka train policy` run directory; choose another --out")
        run.mkdir(parents=True, exist_ok=True)
        # no checkpoint to continue: whatever an attempt killed before its first one left is not this run's
        shutil.rmtree(run / "checkpoints", ignore_errors=True)
        write_json_atomic(run / "config.json", asdict(cfg))
        trainer.load_datasets()
        resumed = 0
    if cfg.record:
        trainer.open_recorder()
    if cfg.mode == "offline" and trainer.replay.size == 0:
        raise TrainError("--mode offline: the datasets hold no episodes")
    while trainer.epoch < cfg.epochs:
        row = trainer.run_epoch(on_cycle)
        trainer.save()
        if on_epoch:
            on_epoch(row)
    best = max((h["test_success_rate"] for h in trainer.history), default=None)
    return {"out": str(run), "epochs": trainer.epoch, "resumed_from_epoch": resumed, "history": trainer.history,
            "best_test_success_rate": best, "replay_episodes": trainer.replay.size}
