"""`gcsl`: goal-conditioned behaviour cloning on hindsight goals (Ghosh et al. 2019): every goal of
the minibatch is an achieved goal from the same episode's future (the trainer samples it so), and
the actor imitates the action taken. No critic, so no rewards and no credit assignment: the
CA-free imitation row."""

from __future__ import annotations

from kaoffline.rl.losses import gcsl_loss
from kaoffline.rl.objectives._autograd import step, tensors


def update(agent, batch: dict, cfg, loss_scale: float, state=None) -> tuple[float, float]:
    x, _, u, _ = tensors(agent, batch)
    return step(agent, None, gcsl_loss(agent, x, u), loss_scale)
