"""One optimisation step from autograd losses: the objectives that run `kaoffline.rl.losses` as written."""

from __future__ import annotations

import numpy as np
import torch

from kaoffline.subnormals import flushed_subnormals


def tensors(agent, batch: dict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The normalised (o, g) and (o2, g) rows, the actions and the rewards of a minibatch."""
    x, x2 = agent.batch_inputs(batch)
    u = torch.from_numpy(np.ascontiguousarray(batch["u"], np.float32))
    r = torch.from_numpy(np.ascontiguousarray(batch["r"], np.float32))
    return x, x2, u, r


def step(
    agent, critic_loss: torch.Tensor | None, actor_loss: torch.Tensor | None, loss_scale: float
) -> tuple[float, float]:
    """The gradients at the current parameters (times `loss_scale`), then the Adam steps, as
    `DDPG.update`; a loss None leaves its network untouched (its value reported NaN). The compute
    copies of the weights (`DDPG.weights`) are recast, so a later fast update sees these parameters."""
    with flushed_subnormals():
        nets = [(agent.critic, agent.critic_opt, critic_loss), (agent.actor, agent.actor_opt, actor_loss)]
        nets = [n for n in nets if n[2] is not None]
        grads = [torch.autograd.grad(loss_scale * loss, list(net.parameters())) for net, _, loss in nets]
        for (net, opt, _), gs in zip(nets, grads):
            for p, g in zip(net.parameters(), gs):
                p.grad = g
            opt.step()
    agent.weights.actor.refresh()
    agent.weights.critic.refresh()
    return tuple(float("nan") if loss is None else float(loss.detach()) for loss in (critic_loss, actor_loss))
