"""`ka train policy` settings: defaults from the paper's Appendix A (no torch here, so the
command line parses fast)."""

from __future__ import annotations

from dataclasses import dataclass, field

from kaoffline.data.schema import DataError
from kaoffline.rl.her import HER_STRATEGIES

CA_STRATEGIES = ("none", "ca1", "ca2", "zone")
MODES = ("online", "offline")
PROGRESS_COLUMNS = ("epoch", "test_success_rate", "train_success_rate", "mean_q", "actor_loss", "critic_loss",
                    "env_steps", "wall_time_s", "episodes_stored", "credited_share")
# a change in any of these makes a run directory a different run: refuse to continue it
RESUME_KEYS = ("env_id", "zone", "ca", "her", "mode", "workers", "seed", "datasets", "predictor", "cycles",
               "episodes_per_worker", "batches", "batch_size", "replay_k", "precision", "test_episodes", "buffer_size",
               # the sums of a matrix product split over threads round differently: another count, other bits
               "learner_threads",
               # the replay keeps rewards and key actions worked out with these
               "distribution_length", "offset_length", "min_nominations")


PRECISIONS = ("auto", "fp32", "bf16")


def native_bf16() -> bool:
    """Whether this CPU multiplies bf16 in hardware (AMX or AVX512-BF16, from /proc/cpuinfo):
    there `--precision bf16` is ~1.6x faster; elsewhere oneDNN emulates it, slower than fp32."""
    from pathlib import Path

    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    return " amx_bf16" in flags or " avx512_bf16" in flags


def resolve_precision(precision: str) -> str:
    """`auto` -> what runs here: bf16 where the CPU multiplies bf16 natively, else fp32."""
    return ("bf16" if native_bf16() else "fp32") if precision == "auto" else precision


class TrainError(DataError):
    """A bad `ka train policy` request."""


@dataclass
class PolicyTrainConfig:
    env_id: str
    out: str
    zone: str = "all"
    datasets: list[str] = field(default_factory=list)
    predictor: str | None = None
    ca: str = "none"                 # none | ca1 | ca2 | zone
    her: str = "future"              # future | final | none (the paper's experiments: final)
    epochs: int = 50
    workers: int = 1                 # the paper's MPI workers: 1 (Push), 4 (Slide)
    mode: str = "online"             # online: Algorithm 1; offline: the datasets only
    record: str | None = None
    seed: int = 0
    cycles: int = 50
    episodes_per_worker: int = 2
    batches: int = 40
    batch_size: int = 256
    test_episodes: int = 20          # per worker (the reference: n_test_rollouts 10 x rollout_batch_size 2)
    replay_k: int = 4                # relabel probability 1 - 1/(1+k) = 0.8
    buffer_size: int = 1_000_000     # transitions per worker (the reference: one 1e6 buffer in each MPI process)
    noise_eps: float = 0.2
    random_eps: float = 0.3
    precision: str = "auto"          # auto: bf16 where the CPU multiplies bf16 natively, else fp32
    rollout_procs: int = 0           # processes stepping the rollouts; 0: one per worker, up to the cores
    learner_threads: int = 0         # threads of the updates (the rollouts are idle meanwhile); 0: as many as rollout processes
    distribution_length: int = 5     # D of CA_1 (the paper's Push setting)
    offset_length: int | None = None  # O of CA_2; None: every action up to the first success (the paper)
    min_nominations: int = 2

    def resolved_precision(self) -> str:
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
        from kaoffline.envs import FETCH_ENV_IDS, ZONED_ENV_IDS, ZONES

        checks = [
            (self.env_id in FETCH_ENV_IDS, f"--env {self.env_id}: expected one of {', '.join(FETCH_ENV_IDS)}"),
            (self.zone in ZONES, f"--zone {self.zone}: expected one of {', '.join(ZONES)}"),
            (self.zone == "all" or self.env_id in ZONED_ENV_IDS, f"--zone {self.zone}: {self.env_id} has no goal zones"),
            (self.ca in CA_STRATEGIES, f"--ca {self.ca}: expected one of {', '.join(CA_STRATEGIES)}"),
            (self.her in HER_STRATEGIES, f"--her {self.her}: expected one of {', '.join(HER_STRATEGIES)}"),
            (self.mode in MODES, f"--mode {self.mode}: expected one of {', '.join(MODES)}"),
            (self.epochs > 0 and self.workers > 0 and self.cycles > 0 and self.batch_size > 0,
             "--epochs, --workers, --cycles and --batch-size must be positive"),
            (self.mode == "online" or self.datasets, "--mode offline trains from datasets alone: give at least one --dataset"),
            (self.precision in PRECISIONS, f"--precision {self.precision}: expected one of {', '.join(PRECISIONS)}"),
            (self.rollout_procs >= 0, f"--rollout-procs {self.rollout_procs}: expected 0 (one per worker) or more"),
            (self.learner_threads >= 0, f"--learner-threads {self.learner_threads}: expected 0 (one per rollout process) or more"),
            (self.ca == "none" or self.her != "none", "--ca needs HER goals: use --her future or --her final"),
        ]
        for ok, message in checks:
            if not ok:
                raise TrainError(message)
        needs_predictor = self.ca != "none" and (self.mode == "online" or self.her == "future")
        if needs_predictor and not self.predictor:
            why = "episodes collected during training" if self.mode == "online" else "HER future goals"
            raise TrainError(f"--ca {self.ca}: {why} are credited by the frozen predictor: give --predictor DIR "
                             f"(from `ka train predictor`)")
