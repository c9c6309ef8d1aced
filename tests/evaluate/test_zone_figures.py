"""What the goal-zone figures draw (Figs. 16-17 dot maps, success against goal x) and the zone
table, read back from the matplotlib artists against hand-placed goals."""

import numpy as np
import pytest
from matplotlib.collections import PathCollection

from kaoffline.evaluate import figures, plots
from kaoffline.plotting import pyplot

# three hand goals; the reach at y = 0.75 is x = 1.4263 (the measured reach table)
GOALS = np.array([[1.30, 0.60, 0.42], [1.45, 0.75, 0.42], [1.40, 0.90, 0.42]])
SUCCESS = np.array([True, False, True])
# the reach table (y, x): the boundary is drawn through these points, 0.1 beyond each end
REACH = [
    (0.40, 1.3786),
    (0.50, 1.4025),
    (0.60, 1.4181),
    (0.70, 1.4256),
    (0.75, 1.4263),
    (0.80, 1.4251),
    (0.90, 1.4167),
    (1.00, 1.4002),
    (1.10, 1.3752),
]


@pytest.fixture(autouse=True)
def _close():
    yield
    pyplot().close("all")


def _scatter(ax) -> np.ndarray:
    (dots,) = [c for c in ax.collections if isinstance(c, PathCollection)]
    return np.asarray(dots.get_offsets())


def _boundary(ax):
    (line,) = [ln for ln in ax.lines if ln.get_label() == "arm's reach (near | far)"]
    return np.asarray(line.get_xdata()), np.asarray(line.get_ydata())


def _check_boundary(ax):
    x, y = _boundary(ax)
    # beyond the table's 0.40..1.10 the line holds the end measurements
    ends = [(0.30, 1.3786)], [(1.20, 1.3752)]
    np.testing.assert_allclose(np.c_[y, x], ends[0] + REACH + ends[1], atol=1e-12)
    # the kink at y = 0.75 is on the line, not cut by a chord
    assert np.interp(0.75, y, x) == pytest.approx(1.4263, abs=1e-12)


def test_dot_map_draws_the_masked_goals_and_the_reach():
    _, ax = pyplot().subplots()
    plots.dot_map(ax, GOALS, SUCCESS, "tab:blue", "run success", (1.25, 1.50), (0.55, 0.95))
    np.testing.assert_array_equal(_scatter(ax), [[1.30, 0.60], [1.40, 0.90]])
    assert ax.get_title() == "run success (2)"
    assert ax.get_xlim() == pytest.approx((1.25, 1.50)) and ax.get_ylim() == pytest.approx((0.55, 0.95))
    _check_boundary(ax)


def test_dot_map_limits_keep_the_reach_in_view():
    # x from min(1.30, 1.4263 - 0.1) - 0.05 = 1.25 to 1.45 + 0.05; y from 0.60 - 0.05 to 0.90 + 0.05
    (xlim, ylim) = plots._limits(GOALS)
    assert xlim == pytest.approx((1.25, 1.50)) and ylim == pytest.approx((0.55, 0.95))
    # goals all beyond the reach: the left edge is the reach at y = 0.75 less 0.1, less the pad
    far = GOALS + [0.30, 0, 0]
    assert plots._limits(far)[0] == pytest.approx((1.4263 - 0.1 - 0.05, 1.75 + 0.05))


def test_plot_dot_maps_success_above_failure():
    fig = figures.plot_dot_maps(
        [{"name": "run", "goal": GOALS, "success": SUCCESS}, {"name": "other", "goal": GOALS, "success": ~SUCCESS}]
    )
    (s1, s2), (f1, f2) = np.asarray(fig.axes).reshape(2, 2)
    np.testing.assert_array_equal(_scatter(s1), [[1.30, 0.60], [1.40, 0.90]])
    np.testing.assert_array_equal(_scatter(f1), [[1.45, 0.75]])
    np.testing.assert_array_equal(_scatter(s2), [[1.45, 0.75]])
    np.testing.assert_array_equal(_scatter(f2), [[1.30, 0.60], [1.40, 0.90]])
    assert [a.get_title() for a in (s1, s2, f1, f2)] == [
        "run success (2)",
        "other success (1)",
        "run failure (1)",
        "other failure (2)",
    ]
    for ax in (s1, s2, f1, f2):
        assert ax.get_xlim() == pytest.approx((1.25, 1.50)) and ax.get_ylim() == pytest.approx((0.55, 0.95))
        _check_boundary(ax)


def test_success_by_goal_x_of_hand_bins():
    e = {"goal": GOALS, "success": SUCCESS}
    # bins [1.30, 1.375), [1.375, 1.45 + 1e-9): x 1.30 in the first (1 of 1), 1.40 and 1.45 in the second (1 of 2)
    np.testing.assert_allclose(figures.success_by_goal_x(e, np.array([1.30, 1.375, 1.45 + 1e-9])), [1.0, 0.5])
    # an empty bin is NaN, not 0
    got = figures.success_by_goal_x(e, np.array([1.30, 1.35, 1.39, 1.46]))
    np.testing.assert_array_equal(np.isnan(got), [False, True, False])
    np.testing.assert_allclose(got[[0, 2]], [1.0, 0.5])


def test_plot_success_by_goal_x_draws_the_rates_and_the_reach():
    ax = figures.plot_success_by_goal_x([{"name": "run", "goal": GOALS, "success": SUCCESS}], n_bins=2)
    (rates,) = [ln for ln in ax.lines if ln.get_label() == "run"]
    # bins linspace(1.30, 1.45 + 1e-9, 3): mids 1.3375 and 1.4125
    np.testing.assert_allclose(rates.get_xdata(), [1.3375, 1.4125], atol=1e-9)
    np.testing.assert_allclose(rates.get_ydata(), [1.0, 0.5])
    (reach,) = [ln for ln in ax.lines if ln.get_label() == "arm's reach at y = 0.75"]
    assert list(reach.get_xdata()) == [1.4263, 1.4263]


def _run(name, near_wins, near_n, far_wins, far_n):
    goals = np.array([[1.30, 0.75, 0.42]] * near_n + [[1.50, 0.75, 0.42]] * far_n)
    success = np.array(
        [True] * near_wins + [False] * (near_n - near_wins) + [True] * far_wins + [False] * (far_n - far_wins)
    )
    return {"name": name, "goal": goals, "success": success}


def test_zone_table_winners_need_20_episodes():
    # a: near 15/20 = 0.75, far 5/5 = 1.0 (too few far episodes to win); b: near 20/25 = 0.8, far 12/30 = 0.4
    rows = figures.zone_table([_run("a", 15, 20, 5, 5), _run("b", 20, 25, 12, 30)])
    got = [(r["run"], r["zone"], r["episodes"], r["success_rate"], r["wins_zone"]) for r in rows]
    assert got == [
        ("a", "near", 20, pytest.approx(0.75), False),
        ("a", "far", 5, pytest.approx(1.0), False),
        ("b", "near", 25, pytest.approx(0.8), True),
        ("b", "far", 30, pytest.approx(0.4), True),
    ]
    # exactly 20 episodes are enough: a's near 15/20 wins over b's 19/19, one episode short of 20
    rows = figures.zone_table([_run("a", 15, 20, 0, 0), _run("b", 19, 19, 0, 0)])
    assert [(r["run"], r["zone"], r["wins_zone"]) for r in rows] == [
        ("a", "near", True),
        ("a", "far", False),
        ("b", "near", False),
        ("b", "far", False),
    ]
    # no far goal at all: its rate is None and nobody wins the zone
    assert [r["success_rate"] for r in rows if r["zone"] == "far"] == [None, None]


def test_zone_table_splits_at_the_reach():
    goals = np.array([[1.4263, 0.75, 0.42], [1.4264, 0.75, 0.42]])
    rows = figures.zone_table([{"name": "r", "goal": goals, "success": np.array([True, False])}])
    assert [(r["zone"], r["episodes"], r["success_rate"]) for r in rows] == [("near", 1, 1.0), ("far", 1, 0.0)]
