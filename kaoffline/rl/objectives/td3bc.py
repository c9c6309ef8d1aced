"""`td3bc`: DDPG+HER's actor loss with TD3+BC's normalised behaviour-cloning term (Fujimoto & Gu
2021, eq. 3: lambda = alpha / mean|Q|, `--bc-alpha`), on the hand-written backprop; its critic is
DDPG's, on the minibatch's (credited) rewards. TD3's other two changes (twin critics, delayed and
smoothed targets) are not part of it here: the critic stays the paper's."""

from __future__ import annotations


def update(agent, batch: dict, cfg, loss_scale: float, state=None) -> tuple[float, float]:
    return agent.update(batch, loss_scale, bc_alpha=cfg.bc_alpha)
