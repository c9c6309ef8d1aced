"""Decisive steps of successful FetchSlide episodes: the rate on worker processes, and how success
after a null continuation depends on t.

    .venv/bin/python bench/decisive.py [--episodes 200] [--workers 2] [--search first bisect scan]
    .venv/bin/python bench/decisive.py --study [--study-episodes 40]

1. Rate: scripted FetchSlide episodes are collected in this process; the successful ones go to
   `--workers` processes (the forkserver pool of `kaoffline.collect`), each replaying its episode
   from the recorded state at reset and searching the hold continuation alone (`ka annotate
   --decisive`'s default continuation, under the episode's goal; annotate also searches the hindsight
   goal of every episode), then both (hold, lift). Prints successful episodes/s per search
   against the issue's budget (20/s on 2 workers).
2. Study (`--study`): every t of each successful episode (search "scan"), for scripted Slide and
   Push episodes with and without action noise: how often success is not monotone in t, how often
   hold and lift give different steps, and (`--check-early` episodes of each) whether the early
   stop of a continuation ever gives another outcome than the full rollout.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

TARGET_PER_S = 20.0  # successful Slide episodes/s on 2 workers (the budget)


def successful_episodes(env_id: str, policy: str, noise_std: float, n: int, seed: int) -> list[tuple]:
    """(state at reset, actions) of the successful episodes among the first `n` of a scripted run."""
    from kaoffline.collect import episode_seeds, rollout
    from kaoffline.data.schema import SIM_STATE_KEY
    from kaoffline.envs import make_env
    from kaoffline.policies import make_policy

    env, pi = make_env(env_id), make_policy(policy, env_id, noise_std=noise_std)
    out = []
    for i in range(n):
        ep = rollout(env, pi, *episode_seeds(seed, i))
        if ep["next.success"][-1, 0]:
            out.append((ep[SIM_STATE_KEY][0], ep["action"]))
    return out


# (env, scripted policy, action noise) of the study; more noise than this leaves Slide few successes
STUDY = (
    ("FetchSlide-v4", "scripted", 0.0),
    ("FetchSlide-v4", "scripted", 0.05),
    ("FetchPush-v4", "scripted", 0.0),
    ("FetchPush-v4", "scripted", 0.3),
)

_WORKER: dict = {}


def _setup(env_id: str) -> None:
    from kaoffline.envs import make_env

    _WORKER["env"] = make_env(env_id)


def _decide(task: tuple) -> tuple[dict, int]:
    from kaoffline.annotate.continuations import success_after

    state, actions, search, kinds = task
    res = success_after(_WORKER["env"], state, actions, True, kinds=kinds, search=search)
    return {k: c.step for k, c in res.items()}, sum(c.steps for c in res.values())


def rate(env_id: str, episodes: list[tuple], workers: int, search: str, kinds=("hold",)) -> tuple[float, list, int]:
    """(successful episodes/s, steps per kind per episode, env steps) over `workers` processes."""
    from kaoffline.collect.parallel import forkserver_context

    pool = forkserver_context().Pool(workers, initializer=_setup, initargs=(env_id,))
    try:
        pool.map(_decide, [(episodes[0][0], episodes[0][1], search, kinds)] * workers)  # warm: imports, envs
        t = time.perf_counter()
        results = pool.map(_decide, [(s, a, search, kinds) for s, a in episodes], chunksize=2)
        seconds = time.perf_counter() - t
    finally:
        pool.terminate()
    return len(episodes) / seconds, [r[0] for r in results], sum(r[1] for r in results)


def study(env_id: str, policy: str, noise_std: float, n: int, check_early: int) -> dict:
    from kaoffline.annotate.continuations import success_after
    from kaoffline.credit.decisive import decisive_step
    from kaoffline.envs import make_env

    env = make_env(env_id)
    eps = successful_episodes(env_id, policy, noise_std, n, seed=1)
    non_monotone, differ, early_mismatch, checked = {"hold": 0, "lift": 0}, 0, 0, 0
    steps = {"hold": [], "lift": []}
    search_steps, wrong = {"scan": 0, "first": 0, "bisect": 0}, {"first": 0, "bisect": 0}
    for i, (state, actions) in enumerate(eps):
        res = success_after(env, state, actions, True, search="scan")
        d = {k: decisive_step(c.success_after.astype(bool)) for k, c in res.items()}
        for k in d:
            non_monotone[k] += not d[k].monotone
            steps[k].append(d[k].step)
        differ += d["hold"].step != d["lift"].step
        for search in ("first", "bisect"):
            r = success_after(env, state, actions, True, search=search)
            search_steps[search] += sum(c.steps for c in r.values())
            wrong[search] += sum(r[k].step != d[k].step for k in r)
        search_steps["scan"] += sum(c.steps for c in res.values())
        if i < check_early:
            full = success_after(env, state, actions, True, search="scan", early_exit=False)
            early_mismatch += sum(int((full[k].success_after != res[k].success_after).sum()) for k in res)
            checked += 1
    return {
        "env": env_id,
        "policy": policy,
        "noise": noise_std,
        "episodes": n,
        "successful": len(eps),
        "non_monotone": non_monotone,
        "hold_vs_lift_differ": differ,
        "early_checked": checked,
        "early_mismatch_t": early_mismatch,
        "steps_per_episode": {k: round(v / max(1, len(eps))) for k, v in search_steps.items()},
        "search_not_earliest": wrong,
        "median_step": {k: float(np.median(v)) if v else None for k, v in steps.items()},
    }


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument(
        "--episodes",
        type=int,
        default=200,
        help="scripted FetchSlide episodes collected (the successful ones are timed)",
    )
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--search", nargs="+", default=["first", "bisect"], choices=["scan", "first", "bisect"])
    p.add_argument("--study", action="store_true")
    p.add_argument("--study-episodes", type=int, default=40)
    p.add_argument("--check-early", type=int, default=10)
    p.add_argument("--study-env", nargs="+", default=["FetchSlide-v4", "FetchPush-v4"])
    args = p.parse_args()
    if args.study:
        for env_id, policy, noise in STUDY:
            if env_id in args.study_env:
                print(study(env_id, policy, noise, args.study_episodes, args.check_early), flush=True)
        return
    eps = successful_episodes("FetchSlide-v4", "scripted", 0.0, args.episodes, seed=0)
    print(f"{len(eps)} successful of {args.episodes} scripted FetchSlide episodes, {args.workers} workers")
    found = {}
    # hold alone is what `ka annotate --decisive` runs (its default continuation); both, the study's
    for kinds in (("hold",), ("hold", "lift")):
        for search in args.search:
            r, steps, env_steps = rate("FetchSlide-v4", eps, args.workers, search, kinds)
            found[search, kinds] = steps
            print(
                f"  {search:6s} {'+'.join(kinds):9s}: {r:6.1f} successful episodes/s ({r / TARGET_PER_S:.2f} x the "
                f"{TARGET_PER_S:.0f}/s budget), {env_steps / len(eps):.0f} continuation steps an episode"
            )
    for (search, kinds), steps in found.items():
        if search != "first" and ("first", kinds) in found:
            same = sum(a == b for a, b in zip(steps, found["first", kinds]))
            print(
                f"  {search:6s} gives the earliest success (search 'first') in {same} of {len(steps)} episodes "
                f"({'+'.join(kinds)})"
            )


if __name__ == "__main__":
    from kaoffline.cpu import describe

    print(f"CPU: {describe()}", flush=True)  # a figure without its CPU is not comparable
    main()
