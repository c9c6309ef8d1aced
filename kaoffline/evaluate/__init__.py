"""Evaluation: success statistics (rate, 95% interval, per zone) and the paper's pictures."""

from kaoffline.evaluate.core import episode_outcomes, success_summary, wilson_interval
from kaoffline.evaluate.plots import save_distance_histogram, save_dot_maps
from kaoffline.evaluate.run import evaluate_policy, read_eval

__all__ = [
    "episode_outcomes",
    "evaluate_policy",
    "read_eval",
    "save_distance_histogram",
    "save_dot_maps",
    "success_summary",
    "wilson_interval",
]
