"""DDPG as in the reference DDPG+HER (baselines `her/ddpg.py`), in PyTorch.

Actor: 3 x 256 ReLU, tanh output scaled by max_u. Critic: 3 x 256 ReLU on (o, g, u / max_u).
Target y = r + gamma * Q'(o2, g, pi'(o2)) clipped to [-1/(1-gamma), 0], never masked at the
time limit (Fetch episodes are truncations). Actor loss -Q + action_l2 * mean((pi/max_u)^2).
Both gradients are taken at the same parameters, then both Adam steps; polyak averaging of the
targets once per cycle (`update_targets`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch
from torch import nn

from kaoffline.rl.adam import ReferenceAdam
from kaoffline.rl.backprop import MLPWeights, ddpg_losses_and_grads
from kaoffline.rl.normalizer import Normalizer
from kaoffline.subnormals import flushed_subnormals


@dataclass
class DDPGConfig:
    obs_dim: int = 25
    goal_dim: int = 3
    action_dim: int = 4
    hidden: int = 256
    layers: int = 3
    gamma: float = 0.98
    polyak: float = 0.95
    lr_actor: float = 1e-3
    lr_critic: float = 1e-3
    action_l2: float = 1.0
    max_u: float = 1.0
    clip_obs: float = 200.0
    clip_norm: float = 5.0
    norm_eps: float = 0.01
    clip_return: bool = True  # clip the target to [-1/(1-gamma), 0]
    precision: str = "fp32"  # fp32 | bf16 (hidden layers' products; see kaoffline.rl.backprop)


def mlp(sizes: list[int], out_act: nn.Module | None = None) -> nn.Sequential:
    mods: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        mods.append(nn.Linear(a, b))
        if i < len(sizes) - 2:
            mods.append(nn.ReLU())
    if out_act is not None:
        mods.append(out_act)
    return nn.Sequential(*mods)


def xavier_init(net: nn.Module) -> None:
    """The reference's initialisation (baselines `her/util.py` `nn`: tf.layers.dense with
    `xavier_initializer()` kernels, zero biases): weights U(-a, a), a = sqrt(6 / (fan_in + fan_out))."""
    for m in net.modules():
        if isinstance(m, nn.Linear):
            nn.init.xavier_uniform_(m.weight)
            nn.init.zeros_(m.bias)


class Actor(nn.Module):
    def __init__(self, cfg: DDPGConfig):
        super().__init__()
        self.max_u = cfg.max_u
        self.net = mlp([cfg.obs_dim + cfg.goal_dim] + [cfg.hidden] * cfg.layers + [cfg.action_dim], nn.Tanh())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.max_u * self.net(x)


class Critic(nn.Module):
    def __init__(self, cfg: DDPGConfig):
        super().__init__()
        self.max_u = cfg.max_u
        self.net = mlp([cfg.obs_dim + cfg.goal_dim + cfg.action_dim] + [cfg.hidden] * cfg.layers + [1])

    def forward(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([x, u / self.max_u], dim=-1))[..., 0]


@torch.no_grad()
def polyak_update(net: nn.Module, target: nn.Module, polyak: float) -> None:
    """Polyak averaging, in place: target = polyak * target + (1 - polyak) * net."""
    for p, tp in zip(net.parameters(), target.parameters()):
        tp.mul_(polyak).add_(p, alpha=1.0 - polyak)


class ComputeWeights(NamedTuple):
    """The four networks' weights in the compute dtype (`kaoffline.rl.backprop.MLPWeights`), in
    the order `ddpg_losses_and_grads` takes them."""

    actor: MLPWeights
    critic: MLPWeights
    actor_target: MLPWeights
    critic_target: MLPWeights


class DDPG:
    """Networks, targets, optimisers and normalisers of one DDPG+HER agent."""

    def __init__(self, cfg: DDPGConfig, seed: int = 0):
        self.cfg = cfg
        torch.manual_seed(seed)
        self.actor, self.critic = Actor(cfg), Critic(cfg)
        for net in (self.actor, self.critic):
            xavier_init(net)
        self.actor_target, self.critic_target = Actor(cfg), Critic(cfg)
        self.actor_target.load_state_dict(self.actor.state_dict())
        self.critic_target.load_state_dict(self.critic.state_dict())
        for p in (*self.actor_target.parameters(), *self.critic_target.parameters()):
            p.requires_grad_(False)
        # fused Adam: one kernel per step, not one per parameter and operation (docs/performance.md)
        self.actor_opt = ReferenceAdam(self.actor.parameters(), lr=cfg.lr_actor)
        self.critic_opt = ReferenceAdam(self.critic.parameters(), lr=cfg.lr_critic)
        self.o_norm = Normalizer(cfg.obs_dim, cfg.norm_eps, cfg.clip_obs, cfg.clip_norm)
        self.g_norm = Normalizer(cfg.goal_dim, cfg.norm_eps, cfg.clip_obs, cfg.clip_norm)
        dtype = torch.bfloat16 if cfg.precision == "bf16" else torch.float32
        self.weights = ComputeWeights(
            *(MLPWeights(net.net, dtype) for net in (self.actor, self.critic, self.actor_target, self.critic_target))
        )

    def inputs(self, o: np.ndarray, g: np.ndarray) -> torch.Tensor:
        """Normalised (o, g) rows, the actor's and critic's input."""
        return self._normalised(np.concatenate([o, g], axis=-1).astype(np.float32))

    def batch_inputs(self, batch: dict[str, np.ndarray]) -> tuple[torch.Tensor, torch.Tensor]:
        """`inputs` of (o, g) and (o2, g) for a minibatch, both from one buffer."""
        n, d = batch["o"].shape
        x = np.empty((2 * n, d + self.cfg.goal_dim), np.float32)
        x[:n, :d], x[n:, :d], x[:n, d:], x[n:, d:] = batch["o"], batch["o2"], batch["g"], batch["g"]
        return self._normalised(x).split(n)

    def _normalised(self, x: np.ndarray) -> torch.Tensor:
        """The normalisers' clip, standardise, clip on raw float32 (o, g) rows, in place (no
        temporaries; the same float32 operations as `Normalizer.normalize`)."""
        cfg = self.cfg
        np.clip(x, -cfg.clip_obs, cfg.clip_obs, out=x)
        x -= np.concatenate([self.o_norm.mean, self.g_norm.mean])
        x /= np.concatenate([self.o_norm.std, self.g_norm.std])
        np.clip(x, -cfg.clip_norm, cfg.clip_norm, out=x)
        return torch.from_numpy(x)

    def update(
        self, batch: dict[str, np.ndarray], loss_scale: float = 1.0, bc_alpha: float | None = None
    ) -> tuple[float, float]:
        """One optimisation step on a HER (+CA) minibatch; returns (critic loss, actor loss).
        The losses are `kaoffline.rl.losses.critic_loss` and `actor_loss` (with `bc_alpha`: TD3+BC's).

        `loss_scale` = N sums the gradients of N worker batches of equal size concatenated in `batch`.
        """
        x, x2 = self.batch_inputs(batch)
        u = torch.from_numpy(np.ascontiguousarray(batch["u"], np.float32))
        r = torch.from_numpy(np.ascontiguousarray(batch["r"], np.float32))
        self.weights.actor.refresh()
        self.weights.critic.refresh()
        with flushed_subnormals():
            losses = self.losses_and_grads(x, x2, u, r, loss_scale, bc_alpha=bc_alpha)
            self.critic_opt.step()
            self.actor_opt.step()
        return losses

    def losses_and_grads(self, x, x2, u, r, loss_scale: float = 1.0, **kw) -> tuple[float, float]:
        """`ddpg_losses_and_grads` on this agent's weights and settings; `kw`: its TD3+BC and TD3
        options (`bc_alpha`, `twin`, ...). The gradients land in `.grad`; no optimiser steps."""
        cfg = self.cfg
        return ddpg_losses_and_grads(
            *self.weights,
            x,
            x2,
            u,
            r,
            gamma=cfg.gamma,
            clip_return=cfg.clip_return,
            max_u=cfg.max_u,
            action_l2=cfg.action_l2,
            loss_scale=loss_scale,
            **kw,
        )

    @torch.no_grad()
    def update_targets(self) -> None:
        """Polyak averaging of both targets (`polyak_update`)."""
        for net, target in ((self.actor, self.actor_target), (self.critic, self.critic_target)):
            polyak_update(net, target, self.cfg.polyak)
        for w in (
            self.weights.actor_target,
            self.weights.critic_target,
        ):  # they change once per cycle: cast once per cycle
            w.refresh()

    @torch.no_grad()
    def q_values(self, o: np.ndarray, g: np.ndarray) -> np.ndarray:
        """Q(o, g, pi(o, g)) for rows of o and g (the mean Q of the paper's Fig. 11)."""
        x = self.inputs(o, g)
        return self.critic(x, self.actor(x)).numpy()

    # -- checkpoints --------------------------------------------------------------------------
    def policy_tensors(self) -> dict[str, np.ndarray]:
        """The actor in the format `kaoffline.policies.trained` reads."""
        linears = [m for m in self.actor.net if isinstance(m, nn.Linear)]
        out = {}
        for i, lin in enumerate(linears):
            out[f"actor.{i}.weight"] = lin.weight.detach().numpy().copy()
            out[f"actor.{i}.bias"] = lin.bias.detach().numpy().copy()
        out.update(o_mean=self.o_norm.mean, o_std=self.o_norm.std, g_mean=self.g_norm.mean, g_std=self.g_norm.std)
        return out

    def state_dict(self) -> dict:
        return {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "actor_target": self.actor_target.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "o_norm": self.o_norm.state_dict(),
            "g_norm": self.g_norm.state_dict(),
        }

    def load_state_dict(self, state: dict) -> None:
        for name in ("actor", "critic", "actor_target", "critic_target", "actor_opt", "critic_opt"):
            getattr(self, name).load_state_dict(state[name])
        for w in self.weights:
            w.refresh()
        self.o_norm.load_state_dict(state["o_norm"])
        self.g_norm.load_state_dict(state["g_norm"])
