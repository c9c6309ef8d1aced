"""The decisive step of an episode, from the outcomes of its null continuations. Pure numpy.

success_after[t]: whether the recorded actions a_0..a_t, followed by a null continuation to the
episode's last step, end in success (`kaoffline.annotate.continuations.success_after` simulates them;
t = T-1 has no continuation: the episode's own outcome). The decisive step is the earliest t
with success_after[t] (docs/decisive.md).

Success is monotone in t when it never turns back to failure: F..F T..T. Where it is not (a later
action undoes what an earlier one achieved, then a still later one achieves it again), the
earliest success still answers "from which step on could the agent have stopped", and
`stable` gives the earliest step from which every later one succeeds as well; the two agree
exactly when the sequence is monotone.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from kaoffline.credit.strategies import CreditError


class Decisive(NamedTuple):
    step: int | None  # earliest t with success_after[t]; None: no t succeeds
    monotone: bool  # success_after is F..F T..T (all-F and all-T included)
    stable: int | None  # earliest t with success_after[t:] all True; None: the last t fails


def _as_bool(success_after, ndim: int, name: str) -> np.ndarray:
    s = np.asarray(success_after)
    if s.ndim != ndim or s.shape[-1] == 0:
        raise CreditError(f"{name}: shape {s.shape}, expected {'(T,)' if ndim == 1 else '(E, T)'} with T >= 1")
    if s.dtype != np.bool_:
        if not np.issubdtype(s.dtype, np.integer) or not np.isin(s, (0, 1)).all():
            raise CreditError(f"{name}: {s.dtype} values {np.unique(s)[:5].tolist()}, expected bool (or 0/1)")
        s = s.astype(bool)
    return s


def decisive_step(success_after) -> Decisive:
    """The decisive step of one episode from success_after (T,) bool."""
    step, monotone, stable = decisive_steps(_as_bool(success_after, 1, "success_after")[None])
    return Decisive(None if step[0] < 0 else int(step[0]), bool(monotone[0]), None if stable[0] < 0 else int(stable[0]))


def decisive_steps(success_after) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`decisive_step` over episodes: success_after (E, T) bool -> (step, monotone, stable), each
    (E,), step and stable int64 with -1 for None."""
    s = _as_bool(success_after, 2, "success_after")
    t_len = s.shape[1]
    any_success = s.any(axis=1)
    step = np.where(any_success, np.argmax(s, axis=1), -1)
    # the last failure + 1: the start of the final run of successes (T when the last t fails)
    last_failure = np.where((~s).any(axis=1), t_len - 1 - np.argmax(~s[:, ::-1], axis=1), -1)
    stable = np.where(s[:, -1], last_failure + 1, -1)
    monotone = ~any_success | (step == stable)
    return step.astype(np.int64), monotone, stable.astype(np.int64)


__all__ = ["Decisive", "decisive_step", "decisive_steps"]
