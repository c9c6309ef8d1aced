"""The evaluation's statistics against hand-worked cases."""

import math

import numpy as np
import pytest

from kaoffline.evaluate.core import paired_difference, success_summary, wilson_interval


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
    # 10 of 10 discordant pairs favour a: d = 10/100, half = 1.959964 x sqrt(10 - 100 x 0.1^2) / 100
    # = 1.959964 x 3 / 100 = 0.058799, so the interval excludes 0
    assert d == pytest.approx(0.10)
    assert (lo, hi) == pytest.approx((0.10 - 0.058799, 0.10 + 0.058799), abs=1e-6)
    wa, wb = wilson_interval(70, 100), wilson_interval(60, 100)
    # Wilson in counts form (k + z^2/2 -+ z sqrt(k(n-k)/n + z^2/4)) / (n + z^2), z^2 = 3.841459:
    # 70/100: (71.920729 -+ 1.959964 x sqrt(21 + 0.960365)) / 103.841459 = 0.604151, 0.781051
    # 60/100: (61.920729 -+ 1.959964 x sqrt(24 + 0.960365)) / 103.841459 = 0.502003, 0.690599
    assert wa == pytest.approx((0.604151, 0.781051), abs=1e-6)
    assert wb == pytest.approx((0.502003, 0.690599), abs=1e-6)
    assert wa[0] < wb[1]  # the separate intervals overlap, the paired one does not reach 0
    assert hi - lo < min(wa[1] - wa[0], wb[1] - wb[0])


def test_paired_difference_refuses_unpaired_arrays():
    with pytest.raises(ValueError, match="paired episodes"):
        paired_difference(np.ones(3, bool), np.ones(4, bool))
    assert all(math.isnan(x) for x in paired_difference(np.ones(0, bool), np.ones(0, bool)))


def test_wilson_interval_of_a_hand_worked_case():
    # 8 of 10, z = 1.959964: centre (0.8 + 0.192073) / 1.384146 = 0.716740,
    # half 1.959964 x sqrt(0.016 + 0.009604) / 1.384146 = 0.226579 (Newcombe 1998: 0.4902-0.9433)
    assert wilson_interval(8, 10) == pytest.approx((0.490161, 0.943319), abs=1e-5)


def test_wilson_interval_at_0_and_100_percent():
    # k = 0: centre = half = (z^2 / 2) / (n + z^2), so (0, z^2 / (n + z^2)) = (0, 3.841459 / 13.841459);
    # k = n mirrors it: (n / (n + z^2), 1) = (10 / 13.841459, 1)
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.277533), abs=1e-6)
    assert wilson_interval(10, 10) == pytest.approx((0.722467, 1.0), abs=1e-6)
    assert all(math.isnan(x) for x in wilson_interval(0, 0))


def test_success_summary_of_a_hand_worked_case():
    # the arm reaches x = 1.4263 at y = 0.75 (the measured reach table): near is x <= 1.4263
    goals = np.array([[x, 0.75, 0.42] for x in (1.30, 1.40, 1.45, 1.50, 1.42)])
    success = np.array([True, False, True, False, False])
    final_distance = np.array([0.01, 0.12, 0.03, 0.35, 0.18])
    s = success_summary(success, goals, final_distance)
    assert (s["n_episodes"], s["successes"]) == (5, 2)
    assert s["success_rate"] == pytest.approx(2 / 5)
    # near: x 1.30, 1.40, 1.42 -> 1 of 3 succeed; far: x 1.45, 1.50 -> 1 of 2.
    # Wilson, counts form (k + z^2/2 -+ z sqrt(k(n-k)/n + z^2/4)) / (n + z^2), z^2 = 3.841459:
    # 1/3: (2.920729 -+ 1.959964 x sqrt(2/3 + 0.960365)) / 6.841459 = (2.920729 -+ 2.500035) / 6.841459
    # 1/2: (2.920729 -+ 1.959964 x sqrt(1/2 + 0.960365)) / 5.841459 = (2.920729 -+ 2.368529) / 5.841459
    # 2/5: (3.920729 -+ 1.959964 x sqrt(6/5 + 0.960365)) / 8.841459 = (3.920729 -+ 2.880790) / 8.841459
    assert s["ci95"] == pytest.approx([0.117621, 0.769276], abs=1e-6)
    near, far = s["zones"]["near"], s["zones"]["far"]
    assert (near["n_episodes"], far["n_episodes"]) == (3, 2)
    assert near["success_rate"] == pytest.approx(1 / 3) and far["success_rate"] == pytest.approx(1 / 2)
    assert near["ci95"] == pytest.approx([0.061492, 0.792340], abs=1e-6)
    assert far["ci95"] == pytest.approx([0.094531, 0.905469], abs=1e-6)
    # the failures alone (episodes 1, 3, 4): 0.12, 0.35, 0.18 -> median 0.18, 2 of 3 below 0.2 m
    fails = s["failure_final_distance"]
    assert fails["median"] == pytest.approx(0.18)
    assert fails["share_below_0.2m"] == pytest.approx(2 / 3)


def test_success_summary_at_the_reach_and_without_failures():
    # x exactly at the reach is near, 0.1 mm beyond it far; no failure leaves the distances None
    goals = np.array([[1.4263, 0.75, 0.42], [1.4264, 0.75, 0.42]])
    s = success_summary(np.array([True, True]), goals, np.array([0.01, 0.02]))
    assert s["zones"]["near"]["n_episodes"] == s["zones"]["far"]["n_episodes"] == 1
    assert s["ci95"] == pytest.approx([2 / (2 + 3.841459), 1.0], abs=1e-6)  # 2 of 2: (n / (n + z^2), 1)
    assert s["failure_final_distance"] == {"median": None, "share_below_0.2m": None}
    # no goal in a zone: that zone's rate and interval are None, not 0
    s = success_summary(np.array([False]), goals[:1], np.array([0.3]))
    assert s["zones"]["far"] == {"n_episodes": 0, "success_rate": None, "ci95": None}
    assert s["failure_final_distance"] == {"median": pytest.approx(0.3), "share_below_0.2m": 0.0}
