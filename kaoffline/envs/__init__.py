"""Fetch environments: lean step path, goal zones, sparse reward, contact ground truth."""

from kaoffline.envs.fetch import (
    EPISODE_LENGTH,
    FETCH_ENV_IDS,
    ZONED_ENV_IDS,
    EnvError,
    FetchEnv,
    FetchStep,
    compute_reward,
    compute_success,
    contact_bounds,
    make_env,
)
from kaoffline.envs.zones import ZONES, goal_in_zone, goal_zone, reach_x

__all__ = [
    "contact_bounds",
    "EPISODE_LENGTH", "FETCH_ENV_IDS", "ZONED_ENV_IDS", "ZONES", "EnvError", "FetchEnv", "FetchStep",
    "compute_reward", "compute_success", "goal_in_zone", "goal_zone", "make_env", "reach_x",
]
