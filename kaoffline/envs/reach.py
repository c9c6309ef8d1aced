"""The measurement behind the goal zones: the arm's horizontal reach at table height.

    python -m kaoffline.envs.reach      # prints REACH_X_BY_Y for kaoffline/envs/zones.py

Its own module so that the dependency runs one way: reach -> fetch -> zones.
"""

from __future__ import annotations

import numpy as np

from kaoffline.envs.fetch import FetchEnv
from kaoffline.envs.zones import REACH_Y


def measure_reach(ys=REACH_Y, steps: int = 60) -> np.ndarray:
    """Drive FetchSlide's gripper to each y, then along +x at full speed; the farthest x reached."""
    env = FetchEnv("FetchSlide-v4", max_episode_steps=None)  # one long drive per y, no time limit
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
