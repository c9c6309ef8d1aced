"""Goal zones of FetchSlide: `near` = goals the arm can reach, `far` = goals beyond its reach.

The boundary is the arm's measured horizontal reach at table height: `measure_reach` drives the
gripper of FetchSlide-v4 along +x at fixed y until it stops advancing and records the farthest x
of the grip site. `REACH_X_BY_Y` holds that measurement (regenerate it with
`python -m kaoffline.envs.zones`; a slow test checks it still holds). A goal (x, y) is `near`
when x <= reach_x(y), `far` otherwise.
"""

from __future__ import annotations

import numpy as np

ZONES = ("all", "near", "far")

# Measured with measure_reach() on FetchSlide-v4 (gymnasium-robotics 1.4.2, mujoco 3.3.7):
# y of the sweep and the farthest x the grip site reached at table height.
REACH_Y = np.array([0.40, 0.50, 0.60, 0.70, 0.75, 0.80, 0.90, 1.00, 1.10])
REACH_X_BY_Y = np.array([1.3786, 1.4025, 1.4181, 1.4256, 1.4263, 1.4251, 1.4167, 1.4002, 1.3752])


def reach_x(y) -> np.ndarray:
    """The arm's horizontal reach (m, world x) at world y: the near/far boundary."""
    return np.interp(np.asarray(y, dtype=np.float64), REACH_Y, REACH_X_BY_Y)


def goal_zone(goal) -> np.ndarray:
    """'near' or 'far' for each goal (..., 3)."""
    goal = np.asarray(goal)
    return np.where(goal[..., 0] <= reach_x(goal[..., 1]), "near", "far")


def goal_in_zone(goal, zone: str) -> bool:
    if zone == "all":
        return True
    return bool(goal_zone(goal) == zone)


def measure_reach(ys=REACH_Y, steps: int = 60) -> np.ndarray:
    """Drive FetchSlide's gripper to each y, then along +x at full speed; the farthest x reached."""
    from kaoffline.envs.fetch import FetchEnv

    env = FetchEnv("FetchSlide-v4")
    out = []
    for y in ys:
        env.reset(seed=0)
        for _ in range(steps):  # move to the target y first, at table height
            dy = np.clip((y - env.gripper_pos()[1]) / 0.05, -1, 1)
            env.step(np.array([0.0, dy, 0.0, 0.0], dtype=np.float32))
        best = -np.inf
        for _ in range(steps):
            dy = np.clip((y - env.gripper_pos()[1]) / 0.05, -1, 1)
            env.step(np.array([1.0, dy, 0.0, 0.0], dtype=np.float32))
            best = max(best, env.gripper_pos()[0])
        out.append(best)
    return np.array(out)


if __name__ == "__main__":
    xs = measure_reach()
    for y, x in zip(REACH_Y, xs):
        print(f"y={y:.2f}  reach_x={x:.4f}")
    print("REACH_X_BY_Y =", np.round(xs, 4).tolist())
