"""`td3bc-twin`: `td3bc`'s actor loss on TD3's critic (Fujimoto et al. 2018), which is TD3+BC as
published (Fujimoto & Gu 2021, Algorithm 1): twin critics whose target is the smaller of the two
target critics (`kaoffline.rl.losses.twin_critic_target`), at the target actor's action smoothed
by clipped noise (`smoothed_target_action`), and the actor stepped every `ACTOR_DELAY`-th update.
On the hand-written backprop (`kaoffline.rl.backprop.ddpg_losses_and_grads` with `twin`), fp32;
`tests/rl/test_objectives.py` holds its gradients to these losses under autograd.

The second critic, its target, its Adam and the noise's generator are the objective's state
(checkpointed with the run). The targets keep DDPG+HER's schedule (polyak once per cycle,
`cycle_done`), not TD3's tau = 0.005 after each actor step: the one change here is the critic.
An update that does not step the actor reports the last actor loss."""

from __future__ import annotations

import copy

import numpy as np
import torch

from kaoffline.rl.adam import ReferenceAdam
from kaoffline.rl.backprop import MLPWeights
from kaoffline.rl.ddpg import polyak_update, xavier_init
from kaoffline.rl.objectives._autograd import tensors
from kaoffline.subnormals import flushed_subnormals

# TD3's (Fujimoto et al. 2018, sec. 6.1) and TD3+BC's: noise N(0, 0.2 max_u) clipped to 0.5 max_u,
# the actor every second update
NOISE, NOISE_CLIP, ACTOR_DELAY = 0.2, 0.5, 2


class TwinCritic:
    """The second critic: its network, target and Adam (the agent's `Critic` and `lr_critic`,
    initialised apart from the first, as TD3's), the noise's generator and the update count."""

    def __init__(self, agent, seed: int):
        if agent.cfg.precision != "fp32":  # the config refuses bf16; the twin's weights are fp32 views
            raise ValueError(f"td3bc-twin trains in fp32, not {agent.cfg.precision}")
        # a copy of the first critic re-initialised from a stream of its own: the twins start apart
        self.critic = copy.deepcopy(agent.critic)
        with torch.random.fork_rng():
            torch.manual_seed(seed + 1_000_003)
            xavier_init(self.critic)
        self.critic_target = copy.deepcopy(self.critic)
        for p in self.critic_target.parameters():
            p.requires_grad_(False)
        self.critic_opt = ReferenceAdam(self.critic.parameters(), lr=agent.cfg.lr_critic)
        # fp32: the compute weights are the parameters themselves (steps and loads are in place)
        self.weights = (MLPWeights(self.critic.net, torch.float32), MLPWeights(self.critic_target.net, torch.float32))
        self.rng = np.random.default_rng([seed, 2018])
        self.updates, self.last_actor_loss = 0, float("nan")

    def noise(self, shape) -> torch.Tensor:
        return torch.from_numpy(self.rng.standard_normal(shape, dtype=np.float32))

    def cycle_done(self, agent) -> None:
        """The second target's polyak step, when the agent's targets take theirs (at its polyak)."""
        polyak_update(self.critic, self.critic_target, agent.cfg.polyak)

    def state_dict(self) -> dict:
        return {
            "critic": self.critic.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "rng": self.rng.bit_generator.state,
            "updates": self.updates,
            "last_actor_loss": self.last_actor_loss,
        }

    def load_state_dict(self, state: dict) -> None:
        for name in ("critic", "critic_target", "critic_opt"):
            getattr(self, name).load_state_dict(state[name])
        self.rng.bit_generator.state = state["rng"]
        self.updates, self.last_actor_loss = int(state["updates"]), float(state["last_actor_loss"])


def new_state(cfg, agent) -> TwinCritic:
    return TwinCritic(agent, getattr(cfg, "seed", 0))


def update(agent, batch: dict, cfg, loss_scale: float, state: TwinCritic) -> tuple[float, float]:
    x, x2, u, r = tensors(agent, batch)
    actor_step = state.updates % ACTOR_DELAY == 0
    state.updates += 1
    with flushed_subnormals():
        critic, actor = agent.losses_and_grads(
            x,
            x2,
            u,
            r,
            loss_scale,
            bc_alpha=cfg.bc_alpha,
            twin=state.weights,
            target_noise=NOISE * state.noise(u.shape),  # in units of max_u, as the clip
            noise_clip=NOISE_CLIP,
            actor_step=actor_step,
        )
        agent.critic_opt.step()
        state.critic_opt.step()
        if actor_step:
            agent.actor_opt.step()
            state.last_actor_loss = actor
    return critic, state.last_actor_loss
