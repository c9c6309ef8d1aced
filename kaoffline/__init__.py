"""kaoffline: rewards-prediction credit assignment for goal-conditioned RL, dataset-first.

The pipeline, stage by stage (each a subpackage; each imports only the ones above it):

    envs       make_env, compute_reward, goal zones (reach_x), contact ground truth
    data       the dataset contract, LeRobot v3 / MCAP writers and readers, convert
    policies   random, scripted experts, make_policy
    collect    rollout (the one rollout loop), collect -> datasets

Still to come (open issues): credit (the paper's formulas), predictor, annotate, rl, evaluate.
"""

from kaoffline.collect import CollectConfig, collect, rollout
from kaoffline.data import LeRobotWriter, collect_features, convert, read_frames, read_mcap
from kaoffline.envs import compute_reward, make_env, reach_x
from kaoffline.policies import make_policy

__version__ = "0.1.0"

__all__ = [
    "CollectConfig", "LeRobotWriter", "collect", "collect_features", "compute_reward", "convert", "make_env",
    "make_policy", "reach_x", "read_frames", "read_mcap", "rollout",
]
