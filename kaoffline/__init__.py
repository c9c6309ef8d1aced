"""kaoffline: rewards-prediction credit assignment for goal-conditioned RL, dataset-first.

The pipeline, stage by stage (each a subpackage; each imports only the ones above it):

    envs       make_env, compute_reward, goal zones (reach_x), contact ground truth, exact replay
    data       the dataset contract, LeRobot v3 / MCAP writers and readers, convert, dataset cards, replayable episodes
    credit     the paper's formulas: reward_labels, differential_table, detect_key_action, assign_ca1/ca2/zone
    policies   random, scripted experts, trained checkpoints: make_policy
    predictor  the rewards-prediction model and its offline training: train_predictor
    render     recorded episodes replayed offscreen, the credit strip under each picture: render_dataset (collect --camera films with it)
    collect    rollout / rollout_batch (the one rollout loop), RolloutPool (in processes), collect -> datasets
    annotate   dataset -> annotated dataset: annotate_dataset; decisive steps by null continuations
    rl         DDPG+HER with credit assignment in the minibatch: train_policy
    evaluate   success statistics and the paper's pictures: evaluate_policy
    frames     pandas tables of datasets and eval outputs: episodes_frame, steps_frame, eval_frame
    reproduce  the paper's experiment grid as one resumable command on Ray Tune: reproduce

Beside them, errors, settings, cpu, subnormals, plotting and lazy import no stage, and any stage may
import them; locks goes with data (its refusals are DataErrors, and data.convert takes a lock);
the `ka` commands (kaoffline.cli, the folder cli/) come after every stage. tests/test_import_cycles.py
checks this order.

The names below load on first use (torch only comes in with the stages that need it).
"""

import os

from kaoffline.lazy import lazy_exports

__version__ = "0.1.0"

# Read by torch's OpenMP runtime when torch loads (so: import kaoffline first). With more than one
# learner thread, OpenMP's default spin-wait (300,000 spins at every barrier) stalls a core another
# process needs; a tenth of it is as fast on an idle machine and far less bad beside a busy one
# (the figures: docs/performance.md).
os.environ.setdefault("GOMP_SPINCOUNT", "30000")

_WHERE = {
    "make_env": "envs",
    "compute_reward": "envs",
    "reach_x": "envs",
    "goal_zone": "envs",
    "LeRobotWriter": "data",
    "collect_features": "data",
    "convert": "data",
    "read_frames": "data",
    "read_mcap": "data",
    "reward_labels": "credit",
    "differential_table": "credit",
    "key_action_candidates": "credit",
    "detect_key_action": "credit",
    "assign_ca1": "credit",
    "assign_ca2": "credit",
    "assign_zone": "credit",
    "make_policy": "policies",
    "train_predictor": "predictor.run",
    "load_predictor": "predictor",
    "CollectConfig": "collect",
    "rollout": "collect",
    "rollout_batch": "collect",
    "RolloutPool": "collect",
    # and kaoffline.collect.collect
    "AnnotateConfig": "annotate",
    "annotate_dataset": "annotate",
    "PolicyTrainConfig": "rl",
    "train_policy": "rl",
    "evaluate_policy": "evaluate",
    "episodes_frame": "frames",
    "steps_frame": "frames",
    "eval_frame": "frames",
}

__all__ = sorted(_WHERE)


__getattr__ = lazy_exports(__name__, _WHERE)
