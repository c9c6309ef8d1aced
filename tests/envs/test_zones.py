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
    assert names and not [m for m in names if m.startswith("kaoffline") or m in ("mujoco", "gymnasium", "gymnasium_robotics")]
