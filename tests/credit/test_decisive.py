"""The decisive step from per-t continuation outcomes: hand-worked arrays."""

import numpy as np
import pytest

from kaoffline.credit.decisive import Decisive, decisive_step, decisive_steps
from kaoffline.credit.strategies import CreditError

F, T = False, True


@pytest.mark.parametrize(
    "seq, want",
    [
        ([T, T, T, T], Decisive(0, True, 0)),  # success from the first step
        ([F, F, F, F], Decisive(None, True, None)),  # no continuation succeeds (nor the episode)
        ([F, F, T, T], Decisive(2, True, 2)),
        ([F, F, F, T], Decisive(3, True, 3)),  # only the episode itself: decisive at the last step
        ([T], Decisive(0, True, 0)),
        ([F, T, F, T, T], Decisive(1, False, 3)),  # undone at t=2, achieved again at t=3
        ([T, F, F, T], Decisive(0, False, 3)),
        ([F, T, T, F], Decisive(1, False, None)),  # succeeds, then the last step fails
        ([T, F], Decisive(0, False, None)),
    ],
)
def test_decisive_step_of_hand_worked_sequences(seq, want):
    assert decisive_step(np.array(seq)) == want
    assert decisive_step([int(x) for x in seq]) == want  # 0/1 integers read as bool


def test_batched_equals_one_at_a_time():
    rows = np.array([[T, T, T, T], [F, F, F, F], [F, F, T, T], [F, T, F, T], [T, F, F, T], [F, T, T, F]])
    step, monotone, stable = decisive_steps(rows)
    assert step.tolist() == [0, -1, 2, 1, 0, 1]
    assert monotone.tolist() == [T, T, T, F, F, F]
    assert stable.tolist() == [0, -1, 2, 3, 3, -1]
    assert step.dtype == stable.dtype == np.int64


def test_every_short_sequence_against_the_definitions():
    """All 2^6 sequences: earliest True; monotone = no True before a False; stable = first t of the final all-True run."""
    import itertools

    rows = np.array(list(itertools.product([F, T], repeat=6)))
    step, monotone, stable = decisive_steps(rows)
    for s, a, m, b in zip(rows, step, monotone, stable):
        trues = [t for t in range(6) if s[t]]
        assert a == (trues[0] if trues else -1)
        assert m == all(not (s[i] and not s[j]) for i in range(6) for j in range(i + 1, 6))
        assert b == (min(t for t in range(6) if s[t:].all()) if s[-1] else -1)


@pytest.mark.parametrize(
    "bad, match",
    [
        (np.zeros((2, 3), bool), r"shape \(2, 3\), expected \(T,\)"),
        (np.zeros(0, bool), r"shape \(0,\), expected \(T,\) with T >= 1"),
        (np.array([0, 2, 1]), r"int64 values \[0, 1, 2\], expected bool"),
        (np.array([0.0, 1.0]), r"float64 values"),
    ],
)
def test_bad_input_is_one_line(bad, match):
    with pytest.raises(CreditError, match=match) as e:
        decisive_step(bad)
    assert "\n" not in str(e.value)
