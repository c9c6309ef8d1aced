"""The data contract: LeRobot v3 and MCAP readers/writers, feature names, provenance."""

from kaoffline.data.convert import convert, load_episodes, load_frames
from kaoffline.data.episodes import frames_to_episodes, stack_episodes
from kaoffline.data.mcap_io import read_mcap, write_mcap
from kaoffline.data.reader import read_frames, read_info, read_provenance
from kaoffline.data.schema import CONTRACT_KEYS, FPS, DataError, check_episode, collect_features
from kaoffline.data.writer import LeRobotWriter

__all__ = [
    "CONTRACT_KEYS",
    "FPS",
    "DataError",
    "LeRobotWriter",
    "check_episode",
    "collect_features",
    "convert",
    "frames_to_episodes",
    "load_episodes",
    "load_frames",
    "read_frames",
    "read_info",
    "read_mcap",
    "read_provenance",
    "stack_episodes",
    "write_mcap",
]
