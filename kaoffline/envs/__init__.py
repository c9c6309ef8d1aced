"""Fetch environments: lean step path, goal zones, sparse reward, contact ground truth.

Importing this package registers the gymnasium ids in GYMNASIUM_IDS (`kaoffline/FetchPush-v4`,
`kaoffline/FetchSlideFar-v4`, ...) for `gymnasium.make`.
"""

from kaoffline.envs.fetch import (
    EPISODE_LENGTH,
    FETCH_ENV_IDS,
    GYMNASIUM_IDS,
    ZONED_ENV_IDS,
    EnvError,
    FetchEnv,
    check_env_zone,
    compute_reward,
    compute_success,
    contact_bounds,
    make_env,
    register_gymnasium_ids,
)
from kaoffline.envs.zones import ZONES, goal_in_zone, goal_zone, reach_x

register_gymnasium_ids()

__all__ = [
    "contact_bounds",
    "EPISODE_LENGTH",
    "FETCH_ENV_IDS",
    "GYMNASIUM_IDS",
    "ZONED_ENV_IDS",
    "ZONES",
    "EnvError",
    "FetchEnv",
    "check_env_zone",
    "compute_reward",
    "compute_success",
    "goal_in_zone",
    "goal_zone",
    "make_env",
    "reach_x",
]
