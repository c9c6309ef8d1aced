"""`wgcsl`: GCSL weighted by WGCSL's discounted relabelling weight and clipped exponential
advantage (Yang et al. 2022), the advantage from DDPG's critic trained beside it on the
minibatch's (credited) rewards; with `--wgcsl-filter N`, also its best-advantage filter.

dt, the steps from s_t to the state whose achieved goal is the row's goal: goal_t - t for a
relabelled goal (ag[goal_t] is reached after action goal_t - 1); T - t for the episode's own goal,
judged where the episode ends.

The filter keeps the last `QUEUE` advantages, as the authors' code does; its percentile rises by
`--wgcsl-filter-step` per update up to N. Its state is saved with the run's checkpoint."""

from __future__ import annotations

import numpy as np
import torch

from kaoffline.rl.losses import best_advantage_filter, critic_loss, gcsl_loss, wgcsl_weights
from kaoffline.rl.objectives._autograd import step, tensors

QUEUE = 50_000  # the advantages the filter's percentile is taken over (the authors' code)


class AdvantageFilter:
    """The best-advantage filter's threshold: the N-th percentile of the last `size` advantages,
    N = min(updates * step, cap)."""

    def __init__(self, cap: float, step: float, size: int = QUEUE):
        self.cap, self.step = cap, step
        self.queue = np.zeros(size, np.float32)
        self.seen = 0  # advantages ever added (the queue is a ring: the last `size` of them are held)
        self.updates = 0

    @property
    def stored(self) -> int:
        return min(self.seen, len(self.queue))

    @property
    def next(self) -> int:  # where the next advantage goes
        return self.seen % len(self.queue)

    def threshold(self, advantage: np.ndarray) -> float:
        """Add one update's advantages, then the threshold for that update (the authors' order)."""
        a = np.asarray(advantage, np.float32).reshape(-1)[-len(self.queue) :]
        self.queue[(self.next + np.arange(len(a))) % len(self.queue)] = a
        self.seen += len(a)
        self.updates += 1
        return float(np.percentile(self.queue[: self.stored], min(self.updates * self.step, self.cap)))

    def state_dict(self) -> dict:
        return {"queue": self.queue.copy(), "seen": self.seen, "updates": self.updates}

    def load_state_dict(self, state: dict) -> None:
        self.queue = np.array(state["queue"], np.float32)
        self.seen, self.updates = int(state["seen"]), int(state["updates"])


def new_state(cfg, agent=None) -> AdvantageFilter | None:
    """The filter a run keeps across updates; None without one (`--wgcsl-filter 0`)."""
    return AdvantageFilter(cfg.wgcsl_filter, cfg.wgcsl_filter_step) if cfg.wgcsl_filter > 0 else None


def steps_to_goal(batch: dict, horizon: int) -> np.ndarray:
    """dt per row (see the module's docstring)."""
    t, goal_t = batch["t"], batch["goal_t"]
    return np.where(goal_t >= 0, goal_t, horizon) - t


def update(agent, batch: dict, cfg, loss_scale: float, state: AdvantageFilter | None = None) -> tuple[float, float]:
    x, x2, u, r = tensors(agent, batch)
    with torch.no_grad():
        dt = torch.from_numpy(steps_to_goal(batch, batch["horizon"]).astype(np.float32))
        q_data, v = agent.critic(x, u), agent.critic(x, agent.actor(x))
        w = wgcsl_weights(q_data, v, dt, agent.cfg.gamma, cfg.wgcsl_beta, cfg.wgcsl_clip)
        if state is not None:
            advantage = q_data - v
            w = w * best_advantage_filter(advantage, state.threshold(advantage.numpy()))
    return step(agent, critic_loss(agent, x, x2, u, r), gcsl_loss(agent, x, u, w), loss_scale)
