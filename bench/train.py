"""Epoch time of `ka train policy` against Stable-Baselines3's DDPG+HER, measured in the same run.

    .venv/bin/python bench/train.py --cycles 50          # needs: uv sync --group bench

The paper's FetchPush configuration, 1 worker: an epoch is `cycles` x (2 episodes + 40 batches of
256) and 10 deterministic test episodes (in process; `--whole` runs whole `ka train policy
--epochs 1` processes with the trainer's defaults: 20 test episodes per worker, and the paper's
4-worker FetchSlide configuration); both sides use 3 x 256 ReLU actor and critic, Adam 1e-3,
gamma 0.98, HER `future` with k = 4, one learner thread. SB3 runs `learn(cycles x 100 steps)` with
train_freq = 2 episodes and gradient_steps = 40, then 10 test episodes. SB3 has no once-per-cycle
polyak (it averages after every gradient step, tau = 0.05): that costs it 40x more target updates,
which is part of what it is.

"ours" is the default `--precision auto` (bf16 hidden-layer products on CPUs with AMX or
AVX512-BF16, fp32 elsewhere) and, beside it, fp32. Also timed: `--workers 2` with the rollouts in
this process vs in two processes (wall seconds), and credit assignment in the loop (`--ca ca1`:
`final` goals look the reassigned rewards up; `future` goals run the frozen predictor on each
(episode, goal index) pair the first time a minibatch draws it) against no CA. CPU seconds of this
process (the machine's speed wanders; a busy second core does not count against a one-thread
run); wall seconds printed beside them.
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
import warnings
from pathlib import Path
from unittest.mock import patch

import numpy as np
import torch

from kaoffline.cpu import BF16_ENV


def timed(fn):
    c, w = time.process_time(), time.perf_counter()
    out = fn()
    return time.process_time() - c, time.perf_counter() - w, out


def sb3_epoch(cycles: int, seed: int) -> tuple[float, float]:
    from kaoffline.envs.fetch import register_fetch_envs

    register_fetch_envs()
    import gymnasium as gym
    from stable_baselines3 import DDPG, HerReplayBuffer
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.noise import NormalActionNoise

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = gym.make("FetchPush-v4")
        model = DDPG(
            "MultiInputPolicy",
            env,
            learning_rate=1e-3,
            buffer_size=1_000_000,
            learning_starts=100,
            batch_size=256,
            tau=0.05,
            gamma=0.98,
            train_freq=(2, "episode"),
            gradient_steps=40,
            action_noise=NormalActionNoise(np.zeros(4), 0.2 * np.ones(4)),
            replay_buffer_class=HerReplayBuffer,
            replay_buffer_kwargs=dict(n_sampled_goal=4, goal_selection_strategy="future"),
            policy_kwargs=dict(net_arch=[256, 256, 256]),
            seed=seed,
            device="cpu",
            verbose=0,
        )

        def epoch():
            model.learn(total_timesteps=cycles * 100)
            evaluate_policy(model, env, n_eval_episodes=10, deterministic=True)

        cpu, wall, _ = timed(epoch)
    return cpu, wall


def our_epoch(cycles: int, seed: int, work: Path, **kw) -> tuple[float, float]:
    from kaoffline.rl import PolicyTrainConfig, Trainer

    out = work / f"run-{len(list(work.iterdir()))}"
    # 10 test episodes, as SB3's epoch here (the trainer's default is the reference's 20 per worker)
    trainer = Trainer(
        PolicyTrainConfig(env_id="FetchPush-v4", out=str(out), cycles=cycles, seed=seed, test_episodes=10, **kw)
    )
    if trainer.pool is not None:
        trainer.pool.wait_ready()  # process start-up is not part of an epoch
    try:
        cpu, wall, _ = timed(trainer.run_epoch)
    finally:
        trainer.close()
    return cpu, wall


def whole_process(work: Path, *args: str) -> float:
    """Wall seconds of one `ka train policy --epochs 1` process, start-up and checkpoint included."""
    import subprocess
    import sys

    out = work / f"run-{len(list(work.iterdir()))}"
    start = time.perf_counter()
    subprocess.run(
        [
            sys.executable,
            "-m",
            "kaoffline.cli.main",
            "train",
            "policy",
            "--out",
            str(out),
            "--epochs",
            "1",
            "--no-progress",
            *args,
        ],
        check=True,
        capture_output=True,
    )
    return time.perf_counter() - start


SLIDE = ("--env", "FetchSlide-v4", "--workers", "4", "--her", "final")  # the paper's Slide configuration
PUSH = ("--env", "FetchPush-v4")  # 1 worker, as SB3's epoch


def make_predictor(work: Path) -> str:
    from kaoffline.collect import CollectConfig, collect
    from kaoffline.predictor.run import train_predictor
    from kaoffline.predictor.train import TrainConfig

    collect(
        CollectConfig(env_id="FetchPush-v4", policy="scripted", episodes=60, seed=1, out=str(work / "d")),
        progress=False,
    )
    train_predictor([str(work / "d")], str(work / "pred"), TrainConfig(epochs=2, lr=1e-3))
    return str(work / "pred")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cycles", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--skip-sb3", action="store_true")
    ap.add_argument(
        "--skip-workers", action="store_true", help="skip the --workers 2 rows (rollouts in 1 vs 2 processes)"
    )
    ap.add_argument(
        "--whole",
        action="store_true",
        help="also time whole `ka train policy --epochs 1` processes: the "
        "4-worker FetchSlide and the 1-worker FetchPush epoch against SB3's, in wall seconds",
    )
    ap.add_argument("--no-slide", action="store_true", help="with --whole: the FetchPush processes only")
    args = ap.parse_args()
    torch.set_num_threads(1)
    work = Path(tempfile.mkdtemp(prefix="kaoffline-bench-train-"))
    (work / "runs").mkdir()
    runs = work / "runs"
    from kaoffline.rl.config import resolve_precision

    default = resolve_precision("auto")  # what the default `--precision auto` runs on this CPU
    try:
        pred = make_predictor(work)
        rows, whole = {}, {}
        if args.whole:  # whole `ka train policy --epochs 1` processes, on either side of SB3's epoch
            if not args.no_slide:
                whole["slide"] = [whole_process(runs, *SLIDE, "--cycles", str(args.cycles))]
            whole["push"] = [whole_process(runs, *PUSH, "--cycles", str(args.cycles))]
            # the second core, idle while one worker's updates run: two learner threads
            whole["push 2 threads"] = [
                whole_process(runs, *PUSH, "--cycles", str(args.cycles), "--learner-threads", "2")
            ]
        rows[f"ours {default} (default), future"] = our_epoch(args.cycles, args.seed, runs, her="future")
        if not args.skip_sb3:
            rows["SB3 DDPG+HER, future"] = sb3_epoch(args.cycles, args.seed)
            if args.whole:
                whole["push 2 threads"].append(
                    whole_process(runs, *PUSH, "--cycles", str(args.cycles), "--learner-threads", "2")
                )
                whole["push"].append(whole_process(runs, *PUSH, "--cycles", str(args.cycles)))
                if not args.no_slide:
                    whole["slide"].append(whole_process(runs, *SLIDE, "--cycles", str(args.cycles)))
            # the same epoch again right after SB3's: the machine's speed drifts over a minute by
            # up to ~10%, so the ratio takes the mean of the two measurements on either side of SB3's
            rows[f"ours {default} (default), future, again"] = our_epoch(args.cycles, args.seed, runs, her="future")
        else:
            rows[f"ours {default} (default), future, again"] = rows[f"ours {default} (default), future"]
        # each CA row right after the row it is compared with
        rows["ours default, future, CA_1"] = our_epoch(
            args.cycles, args.seed, runs, her="future", ca="ca1", predictor=pred
        )
        rows["ours fp32, future"] = our_epoch(args.cycles, args.seed, runs, her="future", precision="fp32")
        if default == "bf16":  # bf16 units here: the same bf16 arithmetic the way an AVX2 CPU runs it
            with patch.dict(os.environ, {BF16_ENV: "software"}):
                rows["ours bf16 in software, future"] = our_epoch(
                    args.cycles, args.seed, runs, her="future", precision="bf16"
                )
        rows["ours default, final, no CA"] = our_epoch(args.cycles, args.seed, runs, her="final")
        rows["ours default, final, CA_1"] = our_epoch(
            args.cycles, args.seed, runs, her="final", ca="ca1", predictor=pred
        )
        if not args.skip_workers:
            for procs in (1, 2):
                rows[f"ours default, 2 workers, {procs} proc"] = our_epoch(
                    args.cycles, args.seed, runs, her="future", workers=2, rollout_procs=procs
                )
    finally:
        shutil.rmtree(work, ignore_errors=True)
    report(rows, whole, default, args)


def report(rows: dict, whole: dict, default: str, args) -> None:
    print(f"FetchPush-v4, 1 worker, one epoch of {args.cycles} cycles x (2 episodes + 40 x 256) + 10 test episodes")
    for name, (cpu, wall) in rows.items():
        print(f"  {name:34s} {cpu:7.1f} CPU s  {wall:7.1f} wall s")
    if whole:
        sb3_wall = rows["SB3 DDPG+HER, future"][1]
        print(
            f"whole `ka train policy --epochs 1` processes (wall s, start-up and checkpoint included), before / after SB3's "
            f"epoch ({sb3_wall:.1f} wall s):"
        )
        for name, target, what in (
            ("slide", 0.4, "FetchSlide-v4, 4 workers, HER final, 50 x (8 episodes + 40 x 1024), 80 test episodes"),
            ("push", 1 / 3, "FetchPush-v4, 1 worker, 50 x (2 episodes + 40 x 256), 20 test episodes"),
            ("push 2 threads", 1 / 3, "the same with --learner-threads 2"),
        ):
            if name not in whole:
                continue
            before, after = whole[name]
            print(
                f"  {what}: {before:.1f} / {after:.1f} s -> {(before + after) / 2 / sb3_wall:.3f} of SB3's epoch "
                f"(target <= {target:.3f})"
            )
    base = rows[f"ours {default} (default), future"][0]
    around = (base + rows[f"ours {default} (default), future, again"][0]) / 2  # the default, either side of SB3's
    if "SB3 DDPG+HER, future" in rows:
        sb3 = rows["SB3 DDPG+HER, future"][0]
        print(
            f"ours {default} (default) / SB3: {around / sb3:.3f} (mean of the two measurements around SB3's; "
            f"target <= 1/3 = 0.333)   ours fp32 / SB3: {rows['ours fp32, future'][0] / sb3:.3f}"
        )
    print(
        f"CA_1 in the loop, final goals (lookup):      "
        f"{rows['ours default, final, CA_1'][0] / rows['ours default, final, no CA'][0] - 1:+.0%} "
        f"epoch time (target <= 15%)"
    )
    again = rows[f"ours {default} (default), future, again"][0]
    print(
        f"CA_1 in the loop, future goals (predictor):  {rows['ours default, future, CA_1'][0] / again - 1:+.0%} epoch time "
        "(target <= 15%)"
    )
    if "ours bf16 in software, future" in rows:
        print(
            f"bf16 on this CPU's bf16 units vs in software (same arithmetic): "
            f"{rows['ours bf16 in software, future'][0] / around:.2f}x faster"
        )
    if not args.skip_workers:
        one, two = rows["ours default, 2 workers, 1 proc"][1], rows["ours default, 2 workers, 2 proc"][1]
        print(
            f"--workers 2, rollouts in 2 processes vs 1: {one / two:.2f}x faster (wall s: the rollout processes' CPU is not this process's)"
        )


if __name__ == "__main__":
    from kaoffline.cpu import describe

    print(f"CPU: {describe()}", flush=True)  # a figure without its CPU is not comparable
    main()
