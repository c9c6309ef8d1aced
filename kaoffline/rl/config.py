"""`ka train policy` settings: defaults from the paper's Appendix A (no torch here, so the
command line parses fast)."""

from __future__ import annotations

import os
from dataclasses import dataclass, fields

from kaoffline.cpu import native_bf16
from kaoffline.credit import STRATEGY_NAMES, CreditConfig, strategy
from kaoffline.envs import FETCH_ENV_IDS, ZONED_ENV_IDS, ZONES
from kaoffline.errors import KaError
from kaoffline.rl.her import HER_STRATEGIES
from kaoffline.rl.objectives import CRITIC_OPTIONS, OBJECTIVE_NAMES, misplaced_option, objective
from kaoffline.settings import check_fields, flag_of, setting

# the registry's names (none, ca1, ca2, zone and any registered later), read when used
CA_STRATEGIES = STRATEGY_NAMES
MODES = ("online", "offline")
PROGRESS_COLUMNS = (
    "epoch",
    "test_success_rate",
    "train_success_rate",
    "mean_q",
    "actor_loss",
    "critic_loss",
    "env_steps",
    "wall_time_s",
    "episodes_stored",
    "credited_share",
    "rollout_procs",
)
# a change in any of these makes a run directory a different run: refuse to continue it
RESUME_KEYS = (
    "env_id",
    "zone",
    "ca",
    "her",
    "mode",
    "workers",
    "seed",
    "datasets",
    "predictor",
    "cycles",
    "episodes_per_worker",
    "batches",
    "batch_size",
    "replay_k",
    "precision",
    "test_episodes",
    "buffer_size",
    # the sums of a matrix product split over threads round differently: another count, other bits
    "learner_threads",
    # the replay keeps rewards and key actions worked out with these
    "distribution_length",
    "offset_length",
    "min_nominations",
    "objective",
    "bc_alpha",
    "wgcsl_beta",
    "wgcsl_clip",
    "action_l2",
    "wgcsl_filter",
    "wgcsl_filter_step",
    "polyak",
    "clip_return",
)
# what a run that predates a resume key ran with (its config.json lacks the key)
RESUME_DEFAULTS = {
    "objective": "ddpg",
    "bc_alpha": 2.5,
    "wgcsl_beta": 1.0,
    "wgcsl_clip": 10.0,
    "action_l2": 1.0,
    "wgcsl_filter": 0.0,
    "wgcsl_filter_step": 0.01,
    "polyak": 0.95,
    "clip_return": True,
}


def resume_value(key: str, value):
    """A RESUME_KEYS setting as a resume compares it: a path by the file it names (`runs/p`,
    `./runs/p/` and its absolute path are one predictor), anything else as it is."""
    if key not in ("predictor", "datasets") or value is None:
        return value
    return [os.path.realpath(v) for v in value] if isinstance(value, list) else os.path.realpath(value)


def resume_mismatch(saved: dict, now: dict, keys=RESUME_KEYS) -> str | None:
    """The first of `keys` whose setting differs between a run directory's config.json and this
    command (compared by resume_value), or None: the run can continue."""
    return next(
        (k for k in keys if resume_value(k, saved.get(k, RESUME_DEFAULTS.get(k))) != resume_value(k, now.get(k))), None
    )


PRECISIONS = ("auto", "fp32", "bf16")


def resolve_precision(precision: str) -> str:
    """`auto` -> what runs fastest here: bf16 where the CPU multiplies bf16 natively, else fp32
    (`bf16` itself means the same arithmetic on every CPU: natively or in software)."""
    return ("bf16" if native_bf16() else "fp32") if precision == "auto" else precision


class TrainError(KaError, ValueError):
    """A bad `ka train policy` request."""


def _credit_default(name: str):
    """D / O / min_nominations: the credit registry's default and help, one source for both commands."""
    f = next(f for f in fields(CreditConfig) if f.name == name)
    return setting(f.default, **f.metadata)


@dataclass
class PolicyTrainConfig:
    env_id: str = setting(help=f"the Fetch task: {', '.join(FETCH_ENV_IDS)}", flag="--env")
    out: str = setting(help="run directory (the same command on it continues the run)")
    zone: str = setting("all", f"goal zone: {', '.join(ZONES)} (near/far: {', '.join(ZONED_ENV_IDS)} only)")
    datasets: list[str] = setting(
        help="dataset loaded into the replay buffer (repeatable)",
        default_factory=list,
        flag="--dataset",
        dest="dataset",
    )
    predictor: str | None = setting(None, "frozen rewards predictor (`ka train predictor`) for credit assignment")
    ca: str = setting("none", "credit-assignment strategy", choices=lambda: tuple(STRATEGY_NAMES))
    her: str = setting("future", "HER goal relabelling (the paper's experiments: final)", choices=HER_STRATEGIES)
    epochs: int = setting(50, "epochs to train (a continued run goes on up to this many)", min=1)
    workers: int = setting(
        1,
        "the paper's MPI workers: N x episodes-per-worker episodes per cycle, N batches per "
        "step (the paper: 1 Push, 4 Slide)",
        min=1,
    )
    mode: str = setting(
        "online", "online: Algorithm 1 (collects episodes); offline: from the datasets alone", choices=MODES
    )
    record: str | None = setting(None, "write every training rollout into this LeRobot dataset")
    seed: int = setting(0, "random seed", min=0)
    cycles: int = setting(50, "cycles per epoch", min=1)
    episodes_per_worker: int = setting(2, "episodes each worker collects per cycle", min=1)
    batches: int = setting(40, "optimisation steps per cycle", min=1)
    batch_size: int = setting(256, "transitions per minibatch, per worker", min=1)
    polyak: float = setting(
        0.95,
        "target networks after each cycle's updates: target = polyak * target + (1 - polyak) * net (the "
        "reference's 0.95; with --batches 1 the targets move after every update, as in TD3+BC's tau)",
        min=0,
        max=1,
    )
    clip_return: bool = setting(
        True, "do not clip the critic's TD target to [-1/(1-gamma), 0] (the reference clips it)"
    )
    test_episodes: int = setting(
        20,
        "deterministic test episodes per epoch, per worker (the reference: n_test_rollouts 10 x rollout_batch_size 2)",
        min=1,
    )
    replay_k: int = setting(4, "HER relabel probability 1 - 1/(1+k) (4: 0.8)", min=0)
    buffer_size: int = setting(
        1_000_000, "replay transitions per worker (the reference: one 1e6 buffer in each MPI process)", min=1
    )
    noise_eps: float = setting(0.2, "exploration: Gaussian action noise (x max action)", min=0)
    random_eps: float = setting(0.3, "exploration: probability of a uniform random action", min=0, max=1)
    precision: str = setting(
        "auto",
        "bf16: the hidden layers' matrix products in bf16 (output layers, losses and Adam "
        "in fp32), on the CPU's AMX / AVX512-BF16 units or, without them, the same "
        "arithmetic in software (slower than fp32); auto: bf16 where native, else fp32",
        choices=PRECISIONS,
    )
    rollout_procs: int = setting(
        0, "processes stepping the rollouts (0: one per worker, up to the cores; 1: this process)", min=0
    )
    learner_threads: int = setting(
        0, "threads of the updates (the rollouts are idle meanwhile; 0: as many as rollout processes)", min=0
    )
    objective: str = setting(
        "ddpg",
        "the update of --mode offline (online runs are ddpg): "
        + "; ".join(f"{o}: {objective(o).help}" for o in OBJECTIVE_NAMES),
        choices=lambda: tuple(OBJECTIVE_NAMES),
    )
    bc_alpha: float = setting(2.5, "td3bc, td3bc-twin: alpha of lambda = alpha / mean|Q| (TD3+BC's 2.5)", min=0)
    action_l2: float = setting(
        1.0,
        "ddpg, td3bc, td3bc-twin: weight of the actor's action penalty action_l2 * mean((pi / max_u)^2) (the "
        "reference's 1.0; TD3+BC itself has none: beside its BC term it pulls the cloned action toward 0)",
        min=0,
    )
    wgcsl_beta: float = setting(1.0, "wgcsl: beta of the exponential advantage weight exp(beta A)", min=0)
    wgcsl_clip: float = setting(10.0, "wgcsl: the advantage weight's clip (WGCSL's 10)", min=1)
    wgcsl_filter: float = setting(
        0.0,
        "wgcsl: the best-advantage filter's final percentile N: rows whose advantage is below the N-th "
        "percentile of recent ones weigh 0.05 (WGCSL's 80; 0: no filter, the runs before it)",
        min=0,
        max=100,
    )
    wgcsl_filter_step: float = setting(
        0.01, "wgcsl: how far the filter's percentile rises per update, from 0 (WGCSL's 0.01 on Fetch)", min=0
    )
    distribution_length: int = _credit_default("distribution_length")
    offset_length: int | None = _credit_default("offset_length")
    min_nominations: int = _credit_default("min_nominations")

    def resolved_precision(self) -> str:
        """bf16 only for an objective with a bf16 path (the hand-written backprop); `auto` is fp32 for the others."""
        if not objective(self.objective).bf16 and self.precision == "auto":
            return "fp32"
        return resolve_precision(self.precision)

    def rollout_processes(self) -> int:
        """Processes for the rollouts: `rollout_procs`, or one per worker up to the cores this
        process may use; 1 means in this process."""
        import os

        if self.rollout_procs:
            return self.rollout_procs
        return max(1, min(self.workers, len(os.sched_getaffinity(0))))

    def resolved_learner_threads(self) -> int:
        """The updates' threads: `learner_threads`, or one per rollout process (the cores the
        rollouts use sit idle while the updates run)."""
        return self.learner_threads or self.rollout_processes()

    def validate(self) -> None:
        """Every setting, before anything is built, drawn or written: one line naming the option."""
        from kaoffline.envs import check_env_zone  # here: the command line parses without the envs

        check_env_zone(self.env_id, self.zone, TrainError)
        # choices (--ca: the credit registry's) and bounds (D / O / min_nominations: CreditConfig's)
        check_fields(self, TrainError)
        credits = strategy(self.ca).credits
        if self.mode == "offline" and not self.datasets:
            raise TrainError("--mode offline trains from datasets alone: give at least one --dataset")
        if credits and self.her == "none":
            raise TrainError(f"--ca {self.ca} needs HER goals: use --her future or --her final")
        if self.objective != "ddpg" and self.mode != "offline":
            raise TrainError(
                f"--objective {self.objective} chooses the update of offline training: add --mode offline "
                "(online training is DDPG+HER's Algorithm 1)"
            )
        obj = objective(self.objective)
        defaults = {f.name: f.default for f in fields(self)}
        misplaced = misplaced_option(obj.name, {f.name: getattr(self, f.name) for f in fields(self)}, defaults)
        if misplaced:
            key, readers = misplaced
            f = next(f for f in fields(self) if f.name == key)
            given = flag_of(f) if f.default is True else f"{flag_of(f)} {getattr(self, key)}"
            why = ", which trains no critic" if key in CRITIC_OPTIONS and not obj.critic else ""
            raise TrainError(
                f"{given}: only --objective {' or '.join(readers)} reads it, and this run's is {obj.name}{why}"
            )
        if not obj.critic and credits:
            raise TrainError(
                f"--objective {obj.name} trains no critic, and credit assignment enters through the "
                f"critic's rewards: use --ca none (or an objective with a critic)"
            )
        if not obj.bf16 and self.precision == "bf16":
            raise TrainError(
                f"--precision bf16: --objective {obj.name} has no bf16 path (it trains in fp32): "
                "use --precision fp32 or auto"
            )
        if strategy(self.ca).keys == "decisive" and (self.mode != "offline" or self.her != "final"):
            raise TrainError(
                f"--ca {self.ca} credits the decisive steps that `ka annotate --strategy {self.ca}` records: "
                "train with --mode offline --her final on such a dataset (episodes collected during "
                "training, and HER future goals, have no decisive steps)"
            )
        if credits and (self.mode == "online" or self.her == "future") and not self.predictor:
            why = "episodes collected during training" if self.mode == "online" else "HER future goals"
            raise TrainError(
                f"--ca {self.ca}: {why} are credited by the frozen predictor: give --predictor DIR "
                f"(from `ka train predictor`)"
            )
