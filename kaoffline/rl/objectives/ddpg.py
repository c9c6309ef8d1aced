"""`ddpg`: the online DDPG+HER update, on the datasets alone."""

from __future__ import annotations


def update(agent, batch: dict, cfg, loss_scale: float, state=None) -> tuple[float, float]:
    return agent.update(batch, loss_scale)
