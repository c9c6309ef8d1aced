"""Success rates of the scripted experts (no exploration noise), per env and goal zone.

.venv/bin/python bench/experts.py [--episodes 200] [--seed 0]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def success_rate(env_id: str, zone: str, episodes: int, seed: int) -> tuple[float, float]:
    from kaoffline.collect import episode_seeds, rollout
    from kaoffline.envs import make_env
    from kaoffline.policies import make_policy

    env, policy = make_env(env_id, zone=zone), make_policy("scripted", env_id)
    wins = []
    for i in range(episodes):
        reset_seed, rng = episode_seeds(seed, i)
        wins.append(bool(rollout(env, policy, reset_seed, rng)["next.success"][-1, 0]))
    p = float(np.mean(wins))
    return p, 1.96 * np.sqrt(p * (1 - p) / episodes)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    for env_id, zone in [
        ("FetchPush-v4", "all"),
        ("FetchSlide-v4", "all"),
        ("FetchSlide-v4", "near"),
        ("FetchSlide-v4", "far"),
    ]:
        p, ci = success_rate(env_id, zone, args.episodes, args.seed)
        print(
            f"{env_id:14s} zone={zone:4s} scripted expert success {p:6.1%} +- {ci:.1%} (95%, {args.episodes} episodes, seed {args.seed})"
        )


if __name__ == "__main__":
    from kaoffline.cpu import describe

    print(f"CPU: {describe()}", flush=True)  # a figure without its CPU is not comparable
    main()
