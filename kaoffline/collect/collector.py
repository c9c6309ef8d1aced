"""`ka collect`: roll out a behaviour policy in a Fetch env into LeRobot and/or MCAP datasets.

    from kaoffline.collect import CollectConfig, collect
    summary = collect(CollectConfig(env_id="FetchPush-v4", policy="scripted", episodes=100, seed=0,
                                    out="datasets/push-scripted"))

Episodes are written in batches of `flush_every` (batch boundaries depend only on episode
indices, so the same seed gives the same bytes); an interrupted run keeps every batch written and,
on Ctrl-C, the completed episodes of the current one. Running the same command again continues.
A second writer of the same folder is refused while one runs (kaoffline.locks).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from kaoffline.collect.rollout import episode_seeds, rollout
from kaoffline.collect.sinks import Sink, open_sinks, provenance_for
from kaoffline.data.schema import FPS
from kaoffline.data.video import CAMERAS, DEFAULT_SIZE, encode_episode
from kaoffline.errors import KaError
from kaoffline.locks import writer_lock

FORMATS = ("lerobot", "mcap", "both")


class CollectError(KaError, ValueError):
    """A bad `ka collect` request."""


@dataclass
class CollectConfig:
    # metadata: the `ka collect` option of each field (kaoffline.settings)
    env_id: str = field(
        metadata={
            "help": "the Fetch task: FetchReach-v4 | FetchPush-v4 | FetchPickAndPlace-v4 | FetchSlide-v4",
            "flag": "--env",
        }
    )
    out: str = field(metadata={"help": "output folder (continued if it holds the same kind of run)"})
    episodes: int = field(metadata={"help": "episodes the folder holds when done"})
    policy: str = field(
        default="random",
        metadata={
            "help": "random | scripted | scripted-strike | scripted-random-strike (FetchSlide) | PATH to a policy checkpoint"
        },
    )
    zone: str = field(default="all", metadata={"help": "goal zone: all | near | far (FetchSlide-v4 only)"})
    seed: int = field(default=0, metadata={"help": "random seed (episode i is the same whatever the workers)"})
    format: str = field(default="lerobot", metadata={"help": "what to write", "choices": FORMATS})
    workers: int = field(default=1, metadata={"help": "processes stepping the envs"})
    noise_std: float = field(default=0.0, metadata={"help": "Gaussian action noise of the behaviour policy", "min": 0})
    random_eps: float = field(
        default=0.0, metadata={"help": "probability of a uniform random action", "min": 0, "max": 1}
    )
    flush_every: int = field(
        default=100, metadata={"help": "episodes per written batch (one parquet / MCAP file each)", "min": 1}
    )
    camera: str | None = field(
        default=None,
        metadata={
            "help": "also record this camera's video as observation.images.<camera> (LeRobot's video "
            "encoding; the view `ka render` uses)",
            "choices": CAMERAS,
            "none": "none",
        },
    )
    camera_size: int = field(
        default=DEFAULT_SIZE,
        metadata={"help": "camera picture width and height in pixels, even", "min": 16, "max": 2048},
    )
    repo_id: str = field(
        default="", metadata={"help": "the LeRobot repo id (default kaoffline/<folder name>)", "cli": False}
    )

    def validate(self) -> None:
        """Every check, for library callers as for `ka collect`: the fields' bounds and choices
        (kaoffline.settings), the env and zone, then the scripted policy."""
        from kaoffline.envs import check_env_zone
        from kaoffline.settings import check_fields

        check_env_zone(self.env_id, self.zone, CollectError)
        check_fields(self, CollectError)
        if self.episodes <= 0:
            raise CollectError(f"--episodes {self.episodes}: expected a positive number of episodes")
        if self.workers <= 0:
            raise CollectError(f"--workers {self.workers}: expected at least 1")
        if self.camera and self.format == "mcap":
            raise CollectError(
                f"--camera {self.camera}: video goes into the LeRobot dataset, and --format mcap writes none "
                "(use --format lerobot or both)"
            )
        if self.camera_size % 2:
            raise CollectError(f"--camera-size {self.camera_size}: expected an even number of pixels (yuv420p video)")
        if self.policy.startswith("scripted"):  # refuse before any worker starts
            from kaoffline.policies import PolicyError, scripted_policy

            try:
                scripted_policy(self.env_id, self.policy)
            except PolicyError as e:
                raise CollectError(f"--policy {self.policy}: {e}") from None


# -- workers ------------------------------------------------------------------------------------
_WORKER: dict = {}


def _worker_setup(cfg: dict) -> None:
    from kaoffline.envs import make_env
    from kaoffline.policies import make_policy

    if cfg["camera"]:  # an env that renders, the camera of `ka render`; no GL backend: RenderError, one line
        from kaoffline.data.video import camera_key
        from kaoffline.render.scene import open_render_env, picture

        _WORKER["env"] = open_render_env(cfg["env_id"], cfg["zone"], cfg["camera_size"])
        _WORKER["pictures"] = {camera_key(cfg["camera"]): picture}
    else:
        _WORKER["env"] = make_env(cfg["env_id"], zone=cfg["zone"])
        _WORKER["pictures"] = None
    _WORKER["policy"] = make_policy(
        cfg["policy"], cfg["env_id"], noise_std=cfg["noise_std"], random_eps=cfg["random_eps"]
    )
    _WORKER["seed"] = cfg["seed"]


def _run_episodes(indices: list[int]) -> list[dict[str, np.ndarray]]:
    env, policy, seed = _WORKER["env"], _WORKER["policy"], _WORKER["seed"]
    out = []
    for i in indices:
        reset_seed, rng = episode_seeds(seed, i)
        episode = rollout(env, policy, reset_seed, rng, pictures=_WORKER["pictures"])
        for key in _WORKER["pictures"] or ():  # encoded here, in the worker: only the MP4 travels
            episode[key] = encode_episode(episode[key], FPS)
        out.append(episode)
    return out


def iter_episodes(start: int, stop: int, pool=None):
    """Yield (index, episode) for indices start..stop-1, in order, from `pool` or this process."""
    chunk = 4
    batches = [list(range(i, min(i + chunk, stop))) for i in range(start, stop, chunk)]
    results = pool.imap(_run_episodes, batches) if pool is not None else map(_run_episodes, batches)
    for indices, episodes in zip(batches, results):
        yield from zip(indices, episodes)


# -- the command --------------------------------------------------------------------------------
def collect(cfg: CollectConfig, progress: bool = True) -> dict:
    """Collect `cfg.episodes` episodes into `cfg.out`, continuing what is already there."""
    cfg.validate()
    out = Path(cfg.out)
    keys = ("env_id", "zone", "policy", "noise_std", "random_eps", "seed", "camera", "camera_size")
    worker_cfg = {k: getattr(cfg, k) for k in keys}
    if cfg.camera:  # a machine without GL is refused before any worker starts (they would fail one by one)
        _worker_setup(worker_cfg)
    pool = _start_pool(cfg, worker_cfg) if cfg.workers > 1 and cfg.episodes > 4 else None  # warms up meanwhile
    try:
        return _collect(cfg, out, worker_cfg, pool, progress)
    finally:
        if pool is not None:
            pool.terminate()
        if cfg.camera:
            from kaoffline.render.scene import close_render_env

            close_render_env(_WORKER.pop("env"))


def _start_pool(cfg: CollectConfig, worker_cfg: dict):
    from kaoffline.collect.parallel import forkserver_context

    preload = ("lerobot.datasets.video_utils",) if cfg.camera else ()  # the encoder (and torch), once
    return forkserver_context(preload).Pool(cfg.workers, initializer=_worker_setup, initargs=(worker_cfg,))


def _collect(cfg: CollectConfig, out: Path, worker_cfg: dict, pool, progress: bool) -> dict:
    if not cfg.camera:  # (with a camera, collect() set it up before the pool)
        _worker_setup(worker_cfg)  # in-process env: the schema (obs size) and a check that the policy loads
    obs_dim = _WORKER["env"].obs_dim
    meta = provenance_for(cfg, _WORKER["env"], _WORKER["policy"])
    # the inputs are checked: lock the folder before it is read for continuing (kaoffline.locks)
    with writer_lock(out, "--out"):
        return _write(cfg, out, meta, obs_dim, pool, progress)


def _write(cfg: CollectConfig, out: Path, meta: dict, obs_dim: int, pool, progress: bool) -> dict:
    sinks: list[Sink] = open_sinks(out, cfg.format, meta, obs_dim, repo_id=cfg.repo_id or f"kaoffline/{out.name}")
    done = min(s.n_episodes for s in sinks)
    start_time = time.perf_counter()
    n_new, n_success = 0, 0
    buffer: list[dict] = []
    bar = _progress(progress, cfg)
    try:
        with bar:
            task = bar.add_task("collect", total=cfg.episodes, completed=done, rate="", success="")
            for index, episode in iter_episodes(done, cfg.episodes, pool):
                buffer.append(episode)
                n_new += 1
                n_success += bool(episode["next.success"][-1, 0])
                if (index + 1) % cfg.flush_every == 0 or index + 1 == cfg.episodes:
                    for s in sinks:
                        s.append(buffer)
                    buffer = []
                elapsed = time.perf_counter() - start_time
                bar.update(
                    task, advance=1, rate=f"{n_new / elapsed:.1f} ep/s", success=f"success {n_success / n_new:.0%}"
                )
    except KeyboardInterrupt:
        for s in sinks:
            s.append(buffer)  # every completed episode stays
        raise
    for s in sinks:
        s.close()
    elapsed = time.perf_counter() - start_time
    return {
        "out": str(out),
        "format": cfg.format,
        "episodes": sinks[0].n_episodes,
        "new_episodes": n_new,
        "new_success_rate": n_success / n_new if n_new else None,
        "seconds": elapsed,
        "episodes_per_s": n_new / elapsed if n_new else None,
        "paths": [str(s.path) for s in sinks],
        "config": asdict(cfg),
    }


def _progress(enabled: bool, cfg: CollectConfig):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    return Progress(
        TextColumn(f"{cfg.env_id} {cfg.policy}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[rate]}"),
        TextColumn("{task.fields[success]}"),
        TimeRemainingColumn(),
        disable=not enabled,
    )
