"""Rollouts of a trained actor in worker processes: `ka train policy --workers N` on N cores.

    pool = RolloutPool("FetchPush-v4", "all", procs=2, envs_per_proc=4, track_contact=False)
    episodes = pool.rollout(policy_tensors, policy_config, seed=0, first_index=0, n=8)

Each process holds its own envs and steps them in lockstep with one actor forward per step, as
`rollout_episodes` does in one process. Episodes are seeded by their index alone, and the actor's
forward pass computes each row on its own (`TrainedPolicy.actions`), so the episodes are the same
bytes whatever the number of processes (`tests/collect`) on a given CPU.
"""

from __future__ import annotations

import multiprocessing as mp

import numpy as np

_STATE: dict = {}


def forkserver_context(preload: tuple[str, ...] = ()):
    """The start method of every worker pool here: forkserver, not fork (torch's, numpy's and
    pyarrow's native threads already run in this process), its server preloaded with the
    simulator stack (and the modules `preload`, where the server is not running yet) so that
    workers start warm."""
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(["kaoffline.collect._preload", *preload])
    return ctx


def _setup(env_id: str, zone: str, n_envs: int, track_contact: bool, ready) -> None:
    from kaoffline.envs import make_env

    _STATE["envs"] = [make_env(env_id, zone=zone) for _ in range(n_envs)]
    for env in _STATE["envs"]:
        env.track_contact = track_contact
    ready.put(True)


def _run(task: tuple) -> list[dict[str, np.ndarray]]:
    from kaoffline.collect.rollout import rollout_episodes
    from kaoffline.policies.trained import TrainedPolicy

    tensors, config, noise_std, random_eps, seed, first_index, n = task
    policy = TrainedPolicy(tensors, config, noise_std=noise_std, random_eps=random_eps)
    return rollout_episodes(_STATE["envs"][:n], policy.act_batch, seed, first_index)


def episode_ranges(first_index: int, n: int, procs: int) -> list[tuple[int, int]]:
    """(first index, count) per process: contiguous, as even as possible, at least 2 each (or one
    chunk when n < 4)."""
    k = max(1, min(procs, n // 2))
    bounds = [first_index + (n * i) // k for i in range(k + 1)]
    return [(a, b - a) for a, b in zip(bounds[:-1], bounds[1:])]


class RolloutPool:
    def __init__(self, env_id: str, zone: str, procs: int, envs_per_proc: int, track_contact: bool):
        ctx = forkserver_context()
        self.procs = procs
        self._ready = ctx.Queue()
        self.pool = ctx.Pool(
            procs, initializer=_setup, initargs=(env_id, zone, envs_per_proc, track_contact, self._ready)
        )
        self._started = 0

    def wait_ready(self) -> None:
        """Block until every process has built its envs (they start in the background)."""
        while self._started < self.procs:
            self._ready.get()
            self._started += 1

    def rollout(
        self,
        tensors: dict[str, np.ndarray],
        config: dict,
        seed: int,
        first_index: int,
        n: int,
        noise_std: float = 0.0,
        random_eps: float = 0.0,
    ) -> list[dict[str, np.ndarray]]:
        """Episodes first_index .. first_index + n - 1 of the run seeded `seed`, in index order."""
        tasks = [
            (tensors, config, noise_std, random_eps, seed, start, count)
            for start, count in episode_ranges(first_index, n, self.procs)
        ]
        return [episode for chunk in self.pool.map(_run, tasks) for episode in chunk]

    def close(self) -> None:
        self.pool.terminate()
        self.pool.join()
