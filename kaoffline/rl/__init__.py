"""DDPG+HER with credit assignment in the minibatch (Algorithm 1): normaliser, HER sampler,
episode replay, DDPG, and the training loop behind `ka train policy`.

Names load on first use, so that `kaoffline.rl.config` (the command line's defaults) does not
pull in torch.
"""

from kaoffline.lazy import lazy_exports

_WHERE = {
    "DDPG": "ddpg",
    "DDPGConfig": "ddpg",
    "target_q": "losses",
    "relabel_probability": "her",
    "sample_her_transitions": "her",
    "lookup_rewards": "minibatch_credit",
    "predicted_rewards": "minibatch_credit",
    "variant_rewards": "minibatch_credit",
    "Normalizer": "normalizer",
    "EpisodeBuffer": "buffer",
    "contract_to_rows": "buffer",
    "PolicyTrainConfig": "config",
    "TrainError": "config",
    "Trainer": "train",
    "train_policy": "train",
}

__all__ = sorted(_WHERE)


__getattr__ = lazy_exports(__name__, _WHERE)
