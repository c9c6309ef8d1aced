"""`td3bc-twin`: `td3bc`'s actor loss on TD3's critic (Fujimoto et al. 2018), which is TD3+BC as
published (Fujimoto & Gu 2021, Algorithm 1): twin critics whose target is the smaller of the two
target critics (`kaoffline.rl.losses.twin_critic_target`), at the target actor's action smoothed
by clipped noise (`smoothed_target_action`), and the actor stepped every `ACTOR_DELAY`-th update.
Autograd, fp32.

The second critic, its target, its Adam and the noise's generator are the objective's state
(checkpointed with the run). The targets keep DDPG+HER's schedule (polyak once per cycle,
`cycle_done`), not TD3's tau = 0.005 after each actor step: the one change here is the critic.
An update that does not step the actor reports the last actor loss."""

from __future__ import annotations

import copy

import numpy as np
import torch

from kaoffline.rl.adam import ReferenceAdam
from kaoffline.rl.ddpg import polyak_update, xavier_init
from kaoffline.rl.losses import actor_loss, smoothed_target_action, twin_critic_target
from kaoffline.rl.objectives._autograd import step, tensors

# TD3's (Fujimoto et al. 2018, sec. 6.1) and TD3+BC's: noise N(0, 0.2 max_u) clipped to 0.5 max_u,
# the actor every second update
NOISE, NOISE_CLIP, ACTOR_DELAY = 0.2, 0.5, 2


class TwinCritic:
    """The second critic: its network, target and Adam (the agent's `Critic` and `lr_critic`,
    initialised apart from the first, as TD3's), the noise's generator and the update count."""

    def __init__(self, agent, seed: int):
        # a copy of the first critic re-initialised from a stream of its own: the twins start apart
        self.critic = copy.deepcopy(agent.critic)
        with torch.random.fork_rng():
            torch.manual_seed(seed + 1_000_003)
            xavier_init(self.critic)
        self.critic_target = copy.deepcopy(self.critic)
        for p in self.critic_target.parameters():
            p.requires_grad_(False)
        self.critic_opt = ReferenceAdam(self.critic.parameters(), lr=agent.cfg.lr_critic)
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
    c = agent.cfg
    with torch.no_grad():
        a2 = smoothed_target_action(agent.actor_target(x2), NOISE * c.max_u * state.noise(u.shape), NOISE_CLIP, c.max_u)
        y = twin_critic_target(r, agent.critic_target(x2, a2), state.critic_target(x2, a2), c.gamma, c.clip_return)
    q1_loss = torch.mean(torch.square(y - agent.critic(x, u)))
    q2_loss = torch.mean(torch.square(y - state.critic(x, u)))
    actor = actor_loss(agent, x, u, bc_alpha=cfg.bc_alpha) if state.updates % ACTOR_DELAY == 0 else None
    state.updates += 1
    critic, actor_value = step(agent, q1_loss, actor, loss_scale, extra=[(state.critic, state.critic_opt, q2_loss)])
    if actor is not None:
        state.last_actor_loss = actor_value
    return critic, state.last_actor_loss
