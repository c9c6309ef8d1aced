"""DDPG+HER with credit assignment in the minibatch (Algorithm 1): normaliser, HER sampler,
episode replay, DDPG, and the training loop behind `ka train policy`."""

from kaoffline.rl.ddpg import DDPG, DDPGConfig, target_q
from kaoffline.rl.her import relabel_probability, sample_her_transitions
from kaoffline.rl.minibatch_credit import lookup_rewards, predicted_rewards, variant_rewards
from kaoffline.rl.normalizer import Normalizer
from kaoffline.rl.replay import EpisodeReplay, contract_to_rows
from kaoffline.rl.train import PolicyTrainConfig, TrainError, Trainer, train_policy

__all__ = [
    "DDPG", "DDPGConfig", "EpisodeReplay", "Normalizer", "PolicyTrainConfig", "TrainError", "Trainer", "contract_to_rows",
    "lookup_rewards", "predicted_rewards", "relabel_probability", "sample_her_transitions", "target_q", "train_policy",
    "variant_rewards",
]
