"""`ka annotate --decisive`: the decisive step of each successful episode under each goal variant,
found by exact replay (docs/decisive.md), and key-action accuracy measured against it.

    data = load_replayable_episodes("datasets/slide")
    steps, stats = find_decisive(data, {"orig": None, "final": final_goals}, {"orig": ok, "final": ok_f})

The replays run in `workers` processes (the forkserver pool of `kaoffline.collect`), an episode at
a time, in index order; the result does not depend on the number of processes. Each replayed step
is compared with the recorded observation, so a dataset another simulator recorded is refused
(one line naming the episode and step) instead of annotated with wrong steps.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass

import numpy as np

from kaoffline.annotate.continuations import CONTINUATIONS, success_after
from kaoffline.data.replayable import ReplayData, ReplayError
from kaoffline.envs import contact_bounds
from kaoffline.envs.replay import ReplayedStates
from kaoffline.settings import check_fields, setting

SEARCH = "first"  # exact whatever the shape of success in t (docs/decisive.md: bisect is not)


class DecisiveError(ReplayError):
    """A bad --decisive setting, or a dataset whose replay does not reproduce it."""


@dataclass
class DecisiveConfig:
    """How `ka annotate` finds decisive steps (used with --decisive and by the oracle strategies)."""

    decisive: bool = setting(
        False,
        "also find each successful episode's decisive step by exact replay: writes "
        "annotation.<v>.decisive and reports key-action accuracy against it",
    )
    continuation: str = setting(
        "hold",
        "the null continuation after step t: hold (the gripper stops where it is) "
        "or lift (it rises clear of the object)",
        choices=tuple(CONTINUATIONS),
    )
    workers: int = setting(1, "processes for the replays", min=1)

    def validate(self) -> None:
        check_fields(self, DecisiveError)


_ENV: dict = {}


def _setup(env_id: str, zone: str) -> None:
    from kaoffline.envs import make_env

    _ENV["env"] = make_env(env_id, zone=zone)


def _episode(task: tuple) -> tuple[int, dict[str, int], int, int | None]:
    """(row, {variant: decisive step or -1}, continuation steps, first diverging step or None)."""
    row, initial_state, actions, recorded, wanted, kind = task
    env = _ENV["env"]
    diverged: list[int] = []
    states = ReplayedStates(env, initial_state, actions, recorded, on_diverge=diverged.append)
    out, steps = {}, 0
    for v, goal, final_success in wanted:
        c = success_after(
            env, initial_state, actions, final_success, kinds=(kind,), search=SEARCH, goal=goal, states=states
        )[kind]
        out[v] = -1 if c.step is None else c.step
        steps += c.steps
        if diverged:
            break
    return row, out, steps, (diverged[0] if diverged else None)


def find_decisive(
    data: ReplayData,
    goals: dict[str, np.ndarray | None],
    final_success: dict[str, np.ndarray],
    continuation: str = "hold",
    workers: int = 1,
    progress=None,
) -> tuple[dict[str, np.ndarray], dict]:
    """Decisive steps (E,) int64 per variant (-1: the episode does not end in success under that
    goal, or no step does), and what it took.

    goals[v]: (E, 3) float64 goals of variant v, or None for each episode's own (its recorded
    float64 goal); final_success[v]: (E,) bool, the episode's outcome at its last step under them.
    progress(done, total): called after each episode that needed a replay."""
    if continuation not in CONTINUATIONS:
        raise DecisiveError(f"--continuation {continuation}: expected one of {', '.join(CONTINUATIONS)}")
    n = len(data.actions)
    steps = {v: np.full(n, -1, np.int64) for v in goals}
    tasks = []
    for e in range(n):
        wanted = [
            (v, None if g is None else np.asarray(g[e], np.float64), True)
            for v, g in goals.items()
            if final_success[v][e]
        ]
        if wanted:
            tasks.append((e, data.initial_states[e], data.actions[e], data.observation[e], wanted, continuation))
    start, simulated = time.perf_counter(), 0
    results = _run(tasks, data.env_id, data.zone, workers)
    try:
        for done, (row, found, k, diverged) in enumerate(results, 1):
            if diverged is not None:
                raise DecisiveError(
                    f"{data.root}: episode {int(data.episode_index[row])} replays differently from step "
                    f"{diverged} (another MuJoCo or gymnasium-robotics than recorded it? see "
                    "meta/kaoffline.json 'packages')"
                )
            for v, t in found.items():
                steps[v][row] = t
            simulated += k
            if progress:
                progress(done, len(tasks))
    finally:
        results.close()  # the pool's processes end here, also on an error
    return steps, {
        "episodes_replayed": len(tasks),
        "continuation_steps": simulated,
        "seconds": round(time.perf_counter() - start, 3),
    }


def _run(tasks: list, env_id: str, zone: str, workers: int):
    if workers <= 1 or len(tasks) < 2:
        _setup(env_id, zone)
        yield from map(_episode, tasks)
        return
    from kaoffline.collect.parallel import forkserver_context

    pool = forkserver_context().Pool(min(workers, len(tasks)), initializer=_setup, initargs=(env_id, zone))
    try:
        yield from pool.imap(_episode, tasks)
    finally:
        pool.terminate()
        pool.join()


def decisive_accuracy(
    keys: np.ndarray, decisive: np.ndarray, contact: np.ndarray | None, eligible: np.ndarray, tolerance: int = 1
) -> dict:
    """Key actions against the decisive step, over the `eligible` episodes that have one and a key
    action: exactly on it, within +-tolerance, the histogram of key minus decisive. On those that
    touch the object, the contact ground truth beside it: the decisive step within +-tolerance of
    the last contact over all of them (how often the two ground truths agree), and the key action
    within +-tolerance of the last contact and of the decisive step over those with a key action
    (one denominator for both)."""
    has = eligible & (decisive >= 0)
    keyed = has & (keys >= 0)
    diff = (keys - decisive)[keyed]
    n, k = int(has.sum()), int(keyed.sum())
    out = {
        "episodes": n,
        "with_key_action": k,
        "tolerance_steps": tolerance,
        "exact": int((diff == 0).sum()),
        "exact_share": float((diff == 0).mean()) if k else None,
        "within_tolerance": int((np.abs(diff) <= tolerance).sum()),
        "accuracy": float((np.abs(diff) <= tolerance).mean()) if k else None,
        "key_minus_decisive": {str(d): c for d, c in sorted(Counter(diff.tolist()).items())},
    }
    if contact is not None:
        any_contact, _, last = contact_bounds(contact)
        touched = has & any_contact
        m, mk = int(touched.sum()), int((touched & (keys >= 0)).sum())
        agree = touched & (np.abs(decisive - last) <= tolerance)
        # over the same episodes as `accuracy` (a key action and a decisive step), so the two compare
        key_hit = touched & (keys >= 0) & (np.abs(keys - last) <= tolerance)
        key_on_decisive = touched & (keys >= 0) & (np.abs(keys - decisive) <= tolerance)
        out["contact"] = {
            "episodes": m,
            "with_key_action": mk,
            "decisive_within_last_contact": int(agree.sum()),
            "agreement": float(agree.sum() / m) if m else None,
            "key_within_last_contact": int(key_hit.sum()),
            "key_accuracy": float(key_hit.sum() / mk) if mk else None,
            "key_within_decisive": int(key_on_decisive.sum()),
            "key_decisive_accuracy": float(key_on_decisive.sum() / mk) if mk else None,
            "decisive_minus_last_contact": {
                str(d): c for d, c in sorted(Counter((decisive - last)[touched].tolist()).items())
            },
        }
    return out


__all__ = ["DecisiveConfig", "DecisiveError", "decisive_accuracy", "find_decisive"]
