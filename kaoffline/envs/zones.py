"""Goal zones of FetchSlide: `near` = goals the arm can reach, `far` = goals beyond its reach.

The boundary is the arm's measured horizontal reach at table height: `kaoffline.envs.reach.
measure_reach` drives the gripper of FetchSlide-v4 along +x at fixed y until it stops advancing and
records the farthest x of the grip site. `REACH_X_BY_Y` holds that measurement (regenerate it with
`python -m kaoffline.envs.reach`; a slow test checks it still holds). A goal (x, y) is `near`
when x <= reach_x(y), `far` otherwise.

Plain numpy, no simulator: `kaoffline.envs.fetch` imports this module, never the reverse.
"""

from __future__ import annotations

import numpy as np

ZONES = ("all", "near", "far")

# Measured with measure_reach() on FetchSlide-v4 (gymnasium-robotics 1.4.2, mujoco 3.3.7):
# y of the sweep and the farthest x the grip site reached at table height.
REACH_Y = np.array([0.40, 0.50, 0.60, 0.70, 0.75, 0.80, 0.90, 1.00, 1.10])
REACH_X_BY_Y = np.array([1.3786, 1.4025, 1.4181, 1.4256, 1.4263, 1.4251, 1.4167, 1.4002, 1.3752])


def reach_x(y) -> np.ndarray:
    """The arm's horizontal reach (m, world x) at world y: the near/far boundary, linear between
    the measured y; beyond the table's first and last y, the reach measured there."""
    return np.interp(np.asarray(y, dtype=np.float64), REACH_Y, REACH_X_BY_Y)


def goal_zone(goal) -> np.ndarray:
    """'near' or 'far' for each goal (..., 3)."""
    goal = np.asarray(goal)
    return np.where(goal[..., 0] <= reach_x(goal[..., 1]), "near", "far")


def goal_in_zone(goal, zone: str) -> bool:
    if zone == "all":
        return True
    return bool(goal_zone(goal) == zone)
