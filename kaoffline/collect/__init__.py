"""The one rollout loop and `ka collect`: env rollouts into LeRobot v3 / MCAP datasets."""

from kaoffline.collect.collector import CollectConfig, CollectError, collect
from kaoffline.collect.parallel import RolloutPool
from kaoffline.collect.rollout import episode_seeds, rollout, rollout_batch, rollout_episodes

__all__ = [
    "CollectConfig",
    "CollectError",
    "RolloutPool",
    "collect",
    "episode_seeds",
    "rollout",
    "rollout_batch",
    "rollout_episodes",
]
