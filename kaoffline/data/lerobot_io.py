"""The names `kaoffline.data.lerobot_io` has always offered, now each in the module of its one job:
`arrow` (numpy <-> Arrow), `atomic` (atomic writes), `layout` (the LeRobot v3.0 files' paths,
schemas and metadata), `stats` (LeRobot's statistics in numpy), `writer` (`LeRobotWriter`),
`reader` (reading a dataset) and `episodes` (frames <-> episodes). New code imports from those.
"""

from kaoffline.data.atomic import write_json_atomic
from kaoffline.data.episodes import episodes_array, frames_to_episodes, stack_episodes
from kaoffline.data.layout import DEFAULT_FEATURES, PROVENANCE, arrow_schema, empty_info
from kaoffline.data.layout import json_features as _json_features
from kaoffline.data.reader import dataset_fingerprint, read_frames, read_info, read_provenance
from kaoffline.data.stats import QUANTILES, episode_stats
from kaoffline.data.stats import aggregate_feature as _aggregate_feature
from kaoffline.data.writer import ROW_GROUP_FRAMES, LeRobotWriter, row_groups

__all__ = [
    "DEFAULT_FEATURES", "PROVENANCE", "QUANTILES", "ROW_GROUP_FRAMES", "LeRobotWriter", "arrow_schema",
    "dataset_fingerprint", "empty_info", "episode_stats", "episodes_array", "frames_to_episodes", "read_frames",
    "read_info", "read_provenance", "row_groups", "stack_episodes", "write_json_atomic",
    "_aggregate_feature", "_json_features",  # under the old private names tests/data reaches them by
]
