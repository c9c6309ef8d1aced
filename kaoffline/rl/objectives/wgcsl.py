"""`wgcsl`: GCSL weighted by WGCSL's discounted relabelling weight and clipped exponential
advantage (Yang et al. 2022), the advantage from DDPG's critic trained beside it on the
minibatch's (credited) rewards. The best-advantage filter of the paper's full method is not here.

dt, the steps from s_t to the state whose achieved goal is the row's goal: goal_t - t for a
relabelled goal (ag[goal_t] is reached after action goal_t - 1); T - t for the episode's own goal,
judged where the episode ends."""

from __future__ import annotations

import numpy as np
import torch

from kaoffline.rl.losses import critic_loss, gcsl_loss, wgcsl_weights
from kaoffline.rl.objectives._autograd import step, tensors


def steps_to_goal(batch: dict, horizon: int) -> np.ndarray:
    """dt per row (see the module's docstring)."""
    t, goal_t = batch["t"], batch["goal_t"]
    return np.where(goal_t >= 0, goal_t, horizon) - t


def update(agent, batch: dict, cfg, loss_scale: float) -> tuple[float, float]:
    x, x2, u, r = tensors(agent, batch)
    with torch.no_grad():
        dt = torch.from_numpy(steps_to_goal(batch, batch["horizon"]).astype(np.float32))
        w = wgcsl_weights(
            agent.critic(x, u), agent.critic(x, agent.actor(x)), dt, agent.cfg.gamma, cfg.wgcsl_beta, cfg.wgcsl_clip
        )
    return step(agent, critic_loss(agent, x, x2, u, r), gcsl_loss(agent, x, u, w), loss_scale)
