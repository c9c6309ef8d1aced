"""Collection speed, every figure a ratio against a baseline measured in this run.

    .venv/bin/python bench/collect.py [--env FetchPush-v4] [--episodes 200]

Prints: env steps/s of a plain `gymnasium.make` step loop, of the simulator alone
(`mj_step(nstep=20)` per env step), of `gymnasium.make("kaoffline/<env>")` (our FetchEnv behind
gymnasium's wrappers) and of `kaoffline.collect` into a LeRobot dataset with 1 and 2
workers; the share of collection time spent writing; LeRobot's add_frame/save_episode writer
against ours on the same episodes; and the cost of the substep contact scan.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _time_episodes(reset, step, actions: np.ndarray, seeds: list[int]) -> float:
    """CPU seconds of this process (not wall time: this VM's wall clock includes other guests' steal)."""
    t = time.process_time()
    for seed, episode in zip(seeds, actions):
        reset(seed)
        for a in episode:
            step(a)
    return time.process_time() - t


def gym_loop(env_id: str, actions: np.ndarray, seeds: list[int]) -> float:
    import gymnasium as gym

    from kaoffline.envs.fetch import _gym_env

    _gym_env(env_id)  # registers quietly
    env = gym.make(env_id)
    return _time_episodes(lambda s: env.reset(seed=s), env.step, actions, seeds)


def sim_only(env_id: str, actions: np.ndarray, seeds: list[int]) -> float:
    import mujoco

    from kaoffline.envs import make_env

    env = make_env(env_id)
    m, d = env.model, env.data
    return _time_episodes(lambda s: env.reset(seed=s), lambda a: mujoco.mj_step(m, d, nstep=20), actions, seeds)


def fast_steps(env_id: str, actions: np.ndarray, seeds: list[int], exact_contact: bool) -> float:
    from kaoffline.envs import make_env

    env = make_env(env_id)
    env.exact_contact = exact_contact
    return _time_episodes(lambda s: env.reset(seed=s), env.step, actions, seeds)


def kaoffline_gym_loop(env_id: str, actions: np.ndarray, seeds: list[int]) -> float:
    """`gymnasium.make("kaoffline/<env>")`: FetchEnv behind gymnasium's TimeLimit, OrderEnforcing
    and PassiveEnvChecker wrappers, through the (obs, info) / 5-tuple API."""
    import gymnasium as gym

    import kaoffline.envs  # noqa: F401  (registers the kaoffline/ ids)

    env = gym.make(f"kaoffline/{env_id}")
    return _time_episodes(lambda s: env.reset(seed=s), env.step, actions, seeds)


def collect_run(env_id: str, episodes: int, workers: int, out: Path) -> tuple[float, list]:
    """Time `collect` in a fresh process, as `ka collect` runs it (imports not timed)."""
    import json
    import subprocess

    r = subprocess.run(
        [sys.executable, __file__, "--child", env_id, str(episodes), str(workers), str(out)],
        capture_output=True,
        text=True,
        check=True,
    )
    result = json.loads(r.stdout.strip().splitlines()[-1])
    return result["seconds"], result["writes"]


def _child(env_id: str, episodes: int, workers: int, out: Path) -> None:
    import json

    import pandas  # noqa: F401  (pyarrow imports it on first use: an import, not writing)

    from kaoffline.collect import CollectConfig, collect
    from kaoffline.data.writer import LeRobotWriter

    timed = []
    original = LeRobotWriter.append

    def timed_append(self, eps):
        t = time.perf_counter()
        original(self, eps)
        timed.append(time.perf_counter() - t)

    LeRobotWriter.append = timed_append
    try:
        t = time.perf_counter()
        collect(
            CollectConfig(env_id=env_id, out=str(out), episodes=episodes, policy="random", seed=0, workers=workers),
            progress=False,
        )
        print(json.dumps({"seconds": time.perf_counter() - t, "writes": timed}))
    finally:
        LeRobotWriter.append = original


def lerobot_native_write(episodes: list[dict], root: Path) -> float:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from kaoffline.data.schema import FPS, TASK, collect_features

    features = collect_features(episodes[0]["observation.state"].shape[1])
    t = time.perf_counter()
    ds = LeRobotDataset.create("bench/native", fps=FPS, root=root, features=features, use_videos=False)
    for ep in episodes:
        for i in range(len(ep["action"])):
            ds.add_frame({**{k: ep[k][i] for k in features}, "task": TASK})
        ds.save_episode()
    ds.finalize()
    return time.perf_counter() - t


def main() -> None:
    if sys.argv[1:2] == ["--child"]:
        _, env_id, episodes, workers, out = sys.argv[1:]
        return _child(env_id, int(episodes), int(workers), Path(out))
    p = argparse.ArgumentParser()
    p.add_argument("--env", default="FetchPush-v4")
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--native-episodes", type=int, default=20)
    p.add_argument("--rounds", type=int, default=8, help="interleaved rounds of the in-process timings")
    args = p.parse_args()
    import logging

    logging.getLogger("lerobot.utils.import_utils").setLevel(logging.ERROR)
    import lerobot.datasets.compute_stats  # noqa: F401  (import torch and LeRobot before any timing)
    import lerobot.datasets.feature_utils  # noqa: F401

    import datasets

    datasets.disable_progress_bars()
    from kaoffline.collect import episode_seeds
    from kaoffline.data import collect_features, frames_to_episodes, read_frames
    from kaoffline.data.writer import LeRobotWriter

    n, steps = args.episodes, args.episodes * 50
    seeds = [episode_seeds(0, i)[0] for i in range(n)]
    actions = np.stack([episode_seeds(0, i)[1].uniform(-1, 1, (50, 4)).astype(np.float32) for i in range(n)])
    tmp = Path(tempfile.mkdtemp(prefix="kaoffline-bench-"))
    try:
        # interleaved rounds, so that drift in this machine's speed hits every path alike
        rounds = []
        for r in range(args.rounds):
            part = slice(r * n // args.rounds, (r + 1) * n // args.rounds)
            rounds.append(
                [
                    gym_loop(args.env, actions[part], seeds[part]),
                    sim_only(args.env, actions[part], seeds[part]),
                    fast_steps(args.env, actions[part], seeds[part], exact_contact=False),
                    fast_steps(args.env, actions[part], seeds[part], exact_contact=True),
                    kaoffline_gym_loop(args.env, actions[part], seeds[part]),
                ]
            )
        rounds = np.array(rounds)
        t_gym, t_sim, t_fast, t_scan, t_kgym = rounds.sum(axis=0)
        med = lambda a, b: float(np.median(rounds[:, a] / rounds[:, b]))  # noqa: E731  median per-round ratio
        t_c1 = t_c2 = 0.0
        writes1: list = []
        for r in range(2):
            t, w = collect_run(args.env, n, 1, tmp / f"w1-{r}")
            t_c1, writes1 = t_c1 + t / 2, writes1 + w
            t_c2 += collect_run(args.env, n, 2, tmp / f"w2-{r}")[0] / 2
        writes1 = [w / 2 for w in writes1]
        frames = read_frames(tmp / "w1-0")
        episodes = frames_to_episodes(frames, [k for k in frames if "." in k or k == "action"])[: args.native_episodes]
        t_native = lerobot_native_write(episodes, tmp / "native")
        writer = LeRobotWriter(tmp / "bulk", collect_features(25), "bench/bulk", meta={})
        t = time.perf_counter()
        writer.append(episodes)
        t_bulk = time.perf_counter() - t
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    rate = lambda t: steps / t  # noqa: E731
    print(f"{args.env}, {n} random-policy episodes ({steps} env steps), one process unless stated;")
    print(f"  in-process paths: CPU time in {args.rounds} interleaved rounds, ratios = median of per-round ratios;")
    print("  ka collect: wall time, two runs each, alternating")
    print(f"  gymnasium.make step loop (no writing)   {rate(t_gym):8.0f} steps/s   1.00x  (baseline)")
    print(f"  simulator only, mj_step(nstep=20)        {rate(t_sim):8.0f} steps/s   {med(0, 1):.2f}x gym")
    print(
        f"  kaoffline FetchEnv.step (gated contact)  {rate(t_fast):8.0f} steps/s   {med(0, 2):.2f}x gym   {med(1, 2):.2f}x sim-only"
    )
    print(
        f"  kaoffline FetchEnv.step (scan every substep) {rate(t_scan):4.0f} steps/s   contact gate saves {med(3, 2):.2f}x"
    )
    print(
        f"  gymnasium.make('kaoffline/{args.env}')  {rate(t_kgym):8.0f} steps/s   {med(0, 4):.2f}x gym   "
        f"{med(2, 4):.2f}x FetchEnv.step (the wrappers' cost)"
    )
    print(
        f"  ka collect -> LeRobot, 1 worker          {rate(t_c1):8.0f} steps/s   {t_gym / t_c1:.2f}x gym   {t_sim / t_c1:.2f}x sim-only"
    )
    print(
        f"  ka collect -> LeRobot, 2 workers         {rate(t_c2):8.0f} steps/s   {t_gym / t_c2:.2f}x gym   {t_c1 / t_c2:.2f}x 1 worker"
    )
    print(f"  writing share of 1-worker collection     {sum(writes1) / t_c1:8.1%}")
    print(f"  LeRobot add_frame/save_episode           {args.native_episodes / t_native:8.1f} episodes/s")
    print(
        f"  kaoffline bulk writer, same episodes     {args.native_episodes / t_bulk:8.1f} episodes/s   {t_native / t_bulk:.1f}x LeRobot"
    )
    print("  (ka collect timed in a fresh process around collect(): env and worker start-up and")
    print("   dataset creation included, interpreter imports not)")


if __name__ == "__main__":
    from kaoffline.cpu import describe

    print(f"CPU: {describe()}", flush=True)  # a figure without its CPU is not comparable
    main()
