import numpy as np
import pytest

from kaoffline.envs import make_env, reach_x
from kaoffline.envs.reach import measure_reach
from kaoffline.envs.zones import REACH_X_BY_Y, REACH_Y, goal_zone


@pytest.mark.parametrize("zone", ["near", "far"])
def test_zone_goals_lie_on_their_side_of_the_reach(zone):
    env = make_env("FetchSlide-v4", zone=zone)
    goals = np.array([env.reset(seed=s)[0]["desired_goal"] for s in range(200)])
    beyond = goals[:, 0] > reach_x(goals[:, 1])
    assert beyond.all() if zone == "far" else (~beyond).all()
    assert (goal_zone(goals) == zone).all()


def test_all_zone_has_both_kinds_of_goal():
    env = make_env("FetchSlide-v4")
    zones = goal_zone(np.array([env.reset(seed=s)[0]["desired_goal"] for s in range(200)]))
    assert 0.2 < (zones == "far").mean() < 0.8


@pytest.mark.slow
def test_reach_table_matches_a_fresh_measurement():
    np.testing.assert_allclose(measure_reach(REACH_Y), REACH_X_BY_Y, atol=2e-3)


def test_zones_imports_no_simulator_module():
    """The dependency runs reach -> fetch -> zones, never back (no import cycle)."""
    import ast
    import inspect

    import kaoffline.envs.zones as zones

    tree = ast.parse(inspect.getsource(zones))
    names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    names += [n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    assert names and not [
        m for m in names if m.startswith("kaoffline") or m in ("mujoco", "gymnasium", "gymnasium_robotics")
    ]


# docs/benchmarks.md "Goal zones of FetchSlide-v4": the measured reach, to the millimetre
DOCS_REACH = {
    0.40: 1.379,
    0.50: 1.403,
    0.60: 1.418,
    0.70: 1.426,
    0.75: 1.426,
    0.80: 1.425,
    0.90: 1.417,
    1.00: 1.400,
    1.10: 1.375,
}


def test_reach_at_the_table_ys_is_the_documented_one():
    for y, x in DOCS_REACH.items():
        assert float(reach_x(y)) == pytest.approx(x, abs=5e-4), y
    assert float(reach_x(0.75)) == 1.4263  # the measurement itself at a table y, not interpolated


def test_reach_between_and_beyond_the_table_ys():
    # linear between the measured (0.40, 1.3786), (0.50, 1.4025): midway 1.39055;
    # (0.70, 1.4256) -> (0.75, 1.4263): 0.72 is 2/5 of the way, 1.4256 + 0.4 x 0.0007 = 1.42588;
    # (0.75, 1.4263) -> (0.80, 1.4251): midway 1.4257
    assert reach_x([0.45, 0.72, 0.775]) == pytest.approx([1.39055, 1.42588, 1.4257], abs=1e-9)
    # outside 0.40..1.10 the reach stays at the end measurement (np.interp holds the end values)
    assert reach_x([0.20, 1.50]) == pytest.approx([1.3786, 1.3752], abs=1e-12)


def test_goal_zone_at_the_reach_boundary():
    goals = np.array(
        [
            [1.4263, 0.75, 0.42],
            [1.4263 + 1e-4, 0.75, 0.42],
            [1.4257 - 1e-6, 0.775, 0.42],
            [1.4257 + 1e-4, 0.775, 0.42],
            [1.3786, 0.20, 0.42],
            [1.3787, 0.20, 0.42],
        ]
    )
    assert list(goal_zone(goals)) == ["near", "far", "near", "far", "near", "far"]
    assert goal_zone(np.array([1.4263, 0.75, 0.42])) == "near"  # one goal (3,) as well as (n, 3)
