"""The losses in their readable form, differentiated by autograd: the specification.

`DDPG.update` runs the same DDPG(+TD3+BC) losses through the hand-derived gradients of
`kaoffline.rl.backprop`, and `tests/rl` holds the two to each other; the imitation objectives
(GCSL, WGCSL) run these directly. `agent` is a `kaoffline.rl.ddpg.DDPG`; x, x2 its normalised
(o, g) and (o2, g) rows; u the batch's actions (scaled by max_u), r its rewards.
"""

from __future__ import annotations

import torch


def target_q(reward: torch.Tensor, q_next: torch.Tensor, gamma: float, clip_return: bool = True) -> torch.Tensor:
    """y = r + gamma * Q'(s', pi'(s')), clipped to [-1/(1-gamma), 0]; no done mask (time-limit truncation)."""
    y = reward + gamma * q_next
    return torch.clamp(y, -1.0 / (1.0 - gamma), 0.0) if clip_return else y


def smoothed_target_action(a: torch.Tensor, noise: torch.Tensor, clip: float, max_u: float) -> torch.Tensor:
    """TD3's target policy smoothing (Fujimoto et al. 2018, eq. 14): pi'(s') + clip(noise, -c, c),
    within the action bounds; `noise` is drawn N(0, sigma) by the caller, c = clip * max_u."""
    return torch.clamp(a + torch.clamp(noise, -clip * max_u, clip * max_u), -max_u, max_u)


def twin_critic_target(
    reward: torch.Tensor, q1_next: torch.Tensor, q2_next: torch.Tensor, gamma: float, clip_return: bool = True
) -> torch.Tensor:
    """TD3's clipped double-Q target (Fujimoto et al. 2018, eq. 10): `target_q` on the smaller of
    the two target critics at the (smoothed) target action."""
    return target_q(reward, torch.minimum(q1_next, q2_next), gamma, clip_return)


def critic_loss(agent, x: torch.Tensor, x2: torch.Tensor, u: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
    """DDPG's critic loss, mean((y - Q(s, a))^2) with the target networks' y."""
    cfg = agent.cfg
    with torch.no_grad():
        y = target_q(r, agent.critic_target(x2, agent.actor_target(x2)), cfg.gamma, cfg.clip_return)
    return torch.mean(torch.square(y - agent.critic(x, u)))


def actor_loss(agent, x: torch.Tensor, u: torch.Tensor | None = None, bc_alpha: float | None = None) -> torch.Tensor:
    """DDPG+HER's actor loss, -mean Q(s, pi(s)) + action_l2 mean((pi / max_u)^2), through a fixed
    critic. With `bc_alpha` (TD3+BC, Fujimoto & Gu 2021, eq. 3) the Q term is scaled by
    lambda = alpha / mean|Q(s, pi(s))| (lambda held constant) and mean((pi - a)^2 / max_u^2) added."""
    cfg = agent.cfg
    pi = agent.actor(x)
    q = agent.critic(x, pi)
    lam = 1.0 if bc_alpha is None else bc_alpha / q.abs().mean().detach()
    loss = -lam * torch.mean(q) + cfg.action_l2 * torch.mean(torch.square(pi / cfg.max_u))
    if bc_alpha is not None:
        loss = loss + torch.mean(torch.square((pi - u) / cfg.max_u))
    return loss


def gcsl_loss(agent, x: torch.Tensor, u: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
    """Goal-conditioned behaviour cloning (Ghosh et al. 2019, eq. 3, for a deterministic policy with
    a Gaussian likelihood): mean_i w_i * ||pi(s_i, g_i) - a_i||^2 / max_u^2, w = 1 without weights
    (the mean over rows and action dimensions)."""
    sq = torch.square((agent.actor(x) - u) / agent.cfg.max_u).mean(dim=1)
    return torch.mean(sq if weights is None else weights * sq)


def wgcsl_weights(
    q_data: torch.Tensor, v: torch.Tensor, dt: torch.Tensor, gamma: float, beta: float, clip: float
) -> torch.Tensor:
    """WGCSL's compound weight before its best-advantage filter (Yang et al. 2022, sec. 4):
    gamma^dt (the discounted relabelling weight, dt the steps from s_t to the goal's state) times
    min(exp(beta * A), clip), A(s, a, g) = Q(s, a, g) - V(s, g) with V(s, g) = Q(s, pi(s, g), g)."""
    return torch.pow(gamma, dt) * torch.clamp(torch.exp(beta * (q_data - v)), max=clip)


def best_advantage_filter(advantage: torch.Tensor, threshold: float, eps_min: float = 0.05) -> torch.Tensor:
    """WGCSL's best-advantage weight eps(A) (Yang et al. 2022, sec. 4): 1 where A is at least the
    threshold (the N-th percentile of recent advantages, N rising over training), eps_min (their
    0.05) elsewhere. It multiplies `wgcsl_weights`."""
    return torch.where(advantage >= threshold, 1.0, eps_min)
