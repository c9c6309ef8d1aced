"""`ka eval`: deterministic episodes of a trained policy -> eval.json, dot maps, histogram.

    from kaoffline.evaluate import evaluate_policy
    summary = evaluate_policy("runs/push", "FetchPush-v4", out="runs/push/eval", episodes=1000)

`video=N` also writes the first N episodes, successes and failures, as episode-<i>.mp4 beside
eval.json (`ka eval --video N`): replayed afterwards in a render env from each episode's state at
reset, so the evaluation itself (its envs, episodes and numbers) is the same with or without.
"""

from __future__ import annotations

import contextlib
import json
from pathlib import Path

import numpy as np

from kaoffline.collect.rollout import rollout_episodes
from kaoffline.data.atomic import atomic_dir, write_json_atomic
from kaoffline.envs import make_env
from kaoffline.evaluate.core import episode_outcomes, success_summary
from kaoffline.evaluate.plots import save_distance_histogram, save_dot_maps
from kaoffline.locks import writer_lock
from kaoffline.policies.trained import policy_checkpoint, read_policy

EVAL_STREAM = 2_000_003  # seed offset: evaluation goals differ from training and test goals of the same seed


def evaluate_policy(
    policy: str,
    env_id: str,
    out: str,
    episodes: int = 1000,
    zone: str = "all",
    seed: int = 0,
    record: str | None = None,
    batch: int = 25,
    progress=None,
    video: int = 0,
    video_size: int = 480,
    video_progress=None,
) -> dict:
    """`progress(episodes done, success rate so far)`; `video_progress(videos done, videos)`."""
    if not (isinstance(video, int) and 0 <= video):
        from kaoffline.data.schema import DataError

        raise DataError(f"--video {video}: expected a number of episodes to record, 0 or more")
    pi = read_policy(policy, env_id)
    envs = [make_env(env_id, zone=zone) for _ in range(min(batch, episodes))]
    # the inputs are checked: lock --out (and --record) before anything is written (kaoffline.locks)
    with contextlib.ExitStack() as held:
        if video:
            from kaoffline.render import close_render_env, open_render_env

            render_env = open_render_env(env_id, zone, video_size)  # no GL backend: refused here, before any episode
            held.callback(close_render_env, render_env)
        held.enter_context(writer_lock(out, "--out"))
        if record:
            held.enter_context(writer_lock(record, "--record"))
        return _evaluate(
            pi,
            policy,
            envs,
            env_id,
            Path(out),
            episodes,
            zone,
            seed,
            record,
            progress,
            render_env if video else None,
            video,
            video_progress,
        )


def evaluate_actions(
    act_batch, name: str, env_id: str, out: str, episodes: int = 1000, zone: str = "all", seed: int = 0
):
    """`ka eval`'s evaluation (the same goals, eval.json, episodes.npz, plots) of any policy given as
    `act_batch(obs list, rngs) -> (n, 4)`, e.g. a peer library's; `name` is recorded as its policy."""

    from types import SimpleNamespace

    pi = SimpleNamespace(act_batch=act_batch)
    envs = [make_env(env_id, zone=zone) for _ in range(min(25, episodes))]
    with writer_lock(out, "--out"):
        return _evaluate(pi, name, envs, env_id, Path(out), episodes, zone, seed, None, None, name=name)


def _evaluate(
    pi,
    policy: str,
    envs: list,
    env_id: str,
    out_path: Path,
    episodes: int,
    zone: str,
    seed: int,
    record: str | None,
    progress,
    render_env=None,
    video: int = 0,
    video_progress=None,
    name: str | None = None,
) -> dict:
    if out_path.exists() and (
        not out_path.is_dir() or (any(out_path.iterdir()) and not (out_path / "eval.json").exists())
    ):
        # --out is replaced as a whole when the evaluation is done: never a folder of something else
        from kaoffline.data.schema import DataError

        raise DataError(f"{out_path}: exists and is not a `ka eval` output (no eval.json); choose another --out")
    recorder = _recorder(record, env_id, zone, seed, envs[0], policy) if record else None  # may refuse: first
    done: list[dict] = []
    filmed: list[dict] = []  # the first `video` episodes, whole (the state at reset and actions replay them)
    while len(done) < episodes:
        n = min(len(envs), episodes - len(done))
        eps = rollout_episodes(envs[:n], pi.act_batch, seed + EVAL_STREAM, len(done))
        if recorder is not None:
            recorder.append(eps)
        filmed += eps[: max(0, video - len(filmed))]
        done += [
            {k: e[k] for k in ("next.success", "observation.desired_goal", "next.observation.achieved_goal")}
            for e in eps
        ]
        if progress:
            progress(len(done), float(np.mean([e["next.success"][-1, 0] for e in done])))
    success, goals, final_distance = episode_outcomes(done)
    summary = {
        "policy": name or str(policy_checkpoint(policy)),
        "env_id": env_id,
        "zone": zone,
        "seed": seed,
        **success_summary(success, goals, final_distance),
    }
    title = f"{env_id}"
    videos: list[str] = []

    def write(folder: Path) -> None:
        save_dot_maps(goals, success, folder / "dot_maps.png", title)
        save_distance_histogram(final_distance, success, folder / "failure_distance.png", title)
        np.savez(folder / "episodes.npz", goal=goals, success=success, final_distance=final_distance)
        write_json_atomic(folder / "eval.json", summary)
        if filmed:
            from kaoffline.render import render_recorded

            written = render_recorded(
                render_env,
                filmed,
                folder,
                int(envs[0].metadata["render_fps"]),
                f"{env_id} eval episode",
                progress=video_progress,
            )
            videos.extend(str(out_path / Path(f).name) for f in written)

    atomic_dir(out_path, write)  # a killed evaluation leaves no half folder; a finished one replaces the old
    return {**summary, "out": str(out_path), **({"videos": videos} if videos else {})}


def _recorder(record: str, env_id: str, zone: str, seed: int, env, policy: str):
    from kaoffline.collect.sinks import open_recording, rollout_provenance
    from kaoffline.data.schema import DataError

    spec = {"spec": str(policy), "name": "ddpg-her deterministic", "noise_std": 0.0, "random_eps": 0.0}
    sink = open_recording(record, rollout_provenance(env_id, zone, seed, env, spec), env.obs_dim)
    if sink.n_episodes:
        raise DataError(f"{record}: already holds {sink.n_episodes} episodes; --record wants a new folder")
    return sink


def read_eval(path: str | Path) -> dict:
    return json.loads((Path(path) / "eval.json").read_text())
