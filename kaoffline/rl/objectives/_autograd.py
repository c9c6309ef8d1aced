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


def step(agent, critic_loss: torch.Tensor | None, actor_loss: torch.Tensor, loss_scale: float) -> tuple[float, float]:
    """Both gradients at the current parameters (times `loss_scale`), then both Adam steps, as
    `DDPG.update`; `critic_loss` None leaves the critic untouched. The compute copies of the
    weights (`DDPG.weights`) are recast, so a later fast update sees these parameters."""
    with flushed_subnormals():
        nets = [(agent.actor, agent.actor_opt, actor_loss)]
        if critic_loss is not None:
            nets.insert(0, (agent.critic, agent.critic_opt, critic_loss))
        grads = [torch.autograd.grad(loss_scale * loss, list(net.parameters())) for net, _, loss in nets]
        for (net, opt, _), gs in zip(nets, grads):
            for p, g in zip(net.parameters(), gs):
                p.grad = g
            opt.step()
    agent.weights.actor.refresh()
    agent.weights.critic.refresh()
    return (float(critic_loss.detach()) if critic_loss is not None else float("nan")), float(actor_loss.detach())
