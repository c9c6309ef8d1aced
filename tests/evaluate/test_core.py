"""The evaluation's statistics against hand-worked cases."""

import math

import numpy as np
import pytest

from kaoffline.evaluate.core import paired_difference, wilson_interval


def test_paired_difference_of_a_hand_worked_case():
    a = np.array([1, 1, 1, 0, 0, 1], bool)
    b = np.array([1, 0, 0, 0, 1, 1], bool)
    # per-pair differences 0, 1, 1, 0, -1, 0: mean 1/6, variance 3/6 - 1/36 = 17/36,
    # standard error sqrt(17/36 / 6) = 0.280542, half width 1.959964 x 0.280542 = 0.549852
    d, lo, hi = paired_difference(a, b)
    assert d == pytest.approx(1 / 6)
    assert (lo, hi) == pytest.approx((1 / 6 - 0.549852, 1 / 6 + 0.549852), abs=1e-6)
    # swapping the two flips the sign; identical outcomes give a zero-width interval at 0
    assert paired_difference(b, a) == pytest.approx((-d, -hi, -lo))
    assert paired_difference(a, a) == (0.0, 0.0, 0.0)


def test_paired_difference_is_narrower_than_two_separate_intervals():
    # 90 of 100 pairs agree: the pairing leaves only the 10 discordant ones as noise
    a = np.array([True] * 60 + [True] * 10 + [False] * 30)
    b = np.array([True] * 60 + [False] * 10 + [False] * 30)
    d, lo, hi = paired_difference(a, b)
    assert d == pytest.approx(0.10)
    assert lo > 0   # 10 of 10 discordant pairs favour a
    wa, wb = wilson_interval(70, 100), wilson_interval(60, 100)
    assert wa[0] < wb[1]   # the separate intervals overlap


def test_paired_difference_refuses_unpaired_arrays():
    with pytest.raises(ValueError, match="paired episodes"):
        paired_difference(np.ones(3, bool), np.ones(4, bool))
    assert all(math.isnan(x) for x in paired_difference(np.ones(0, bool), np.ones(0, bool)))


def test_wilson_interval_of_a_hand_worked_case():
    # 8 of 10, z = 1.959964: centre (0.8 + 0.192073) / 1.384146 = 0.716740,
    # half 1.959964 x sqrt(0.016 + 0.009604) / 1.384146 = 0.226579 (Newcombe 1998: 0.4902-0.9433)
    assert wilson_interval(8, 10) == pytest.approx((0.490161, 0.943319), abs=1e-5)
