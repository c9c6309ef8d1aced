"""What a policy's actions do, deterministic, on a few episodes: how hard it drives each action
axis, how high it holds the gripper and how far the object moves. A diagnosis, for policies whose
success fell (results/README.md: far-zone FetchSlide seed 1's last policy).

    .venv/bin/python scripts/action_stats.py --env FetchSlide-v4 --zone far \
        policies/fetchslide-far-none-s1-bf16 results/paper/collapse/fetchslide-far-none-s1-last
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from kaoffline.collect.rollout import rollout_batch  # noqa: E402
from kaoffline.envs.fetch import make_env  # noqa: E402
from kaoffline.policies.trained import read_policy  # noqa: E402


def stats(policy_dir: str, env_id: str, zone: str, episodes: int, seed: int) -> dict:
    policy = read_policy(policy_dir, env_id)
    envs = [make_env(env_id, zone=zone) for _ in range(episodes)]
    rngs = [np.random.default_rng(0) for _ in envs]  # unused: the policy acts deterministically
    eps = rollout_batch(envs, policy.act_batch, [seed + i for i in range(episodes)], rngs)
    a = np.abs(np.concatenate([e["action"] for e in eps]))
    grip_z = np.concatenate([e["next.observation.state"][:, 2] for e in eps])  # the gripper's height, m
    moved = [
        np.linalg.norm(e["next.observation.achieved_goal"][-1, :2] - e["observation.achieved_goal"][0, :2]) for e in eps
    ]
    row = {"policy": policy_dir, "episodes": episodes, "success": np.mean([e["next.success"][-1, 0] for e in eps])}
    row |= {f"|a_{k}| mean": a[:, i].mean() for i, k in enumerate("xyzg")}
    row |= {f"|a_{k}| > 0.99": (a[:, i] > 0.99).mean() for i, k in enumerate("xyzg")}
    return row | {"gripper z, m": float(grip_z.mean()), "object moved, m": float(np.mean(moved))}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("policies", nargs="+", help="policy folders (`ka eval --policy` reads them)")
    ap.add_argument("--env", default="FetchSlide-v4")
    ap.add_argument("--zone", default="all", choices=("all", "near", "far"))
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0, help="episode i resets with seed + i")
    args = ap.parse_args()
    rows = [stats(p, args.env, args.zone, args.episodes, args.seed) for p in args.policies]
    with pd.option_context("display.max_columns", None, "display.width", 200, "display.precision", 3):
        print(pd.DataFrame(rows).set_index("policy").T)
    return 0


if __name__ == "__main__":
    sys.exit(main())
