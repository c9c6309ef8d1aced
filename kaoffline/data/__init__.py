"""The data contract: LeRobot v3 and MCAP readers/writers, feature names, provenance."""

from kaoffline.data.convert import convert, load_episodes, load_frames
from kaoffline.data.lerobot_io import LeRobotWriter, read_frames, read_info, read_provenance, split_episodes, stack_episodes
from kaoffline.data.mcap_io import read_mcap, write_mcap
from kaoffline.data.schema import CONTRACT_KEYS, FPS, DataError, check_episode, collect_features

__all__ = [
    "CONTRACT_KEYS", "FPS", "DataError", "LeRobotWriter", "check_episode", "collect_features", "convert",
    "load_episodes", "load_frames", "stack_episodes",
    "read_frames", "read_info", "read_mcap", "read_provenance", "split_episodes", "write_mcap",
]
