"""The hand-written DDPG gradients (kaoffline.rl.backprop) against autograd on the same losses."""

import numpy as np
import pytest
import torch

from kaoffline.rl import DDPG, DDPGConfig, target_q


def autograd_losses(agent: DDPG, x, x2, u, r, loss_scale: float):
    """The losses of the reference DDPG+HER, differentiated by autograd: the critic's gradient from
    the critic loss, the actor's from the actor loss through a frozen critic."""
    cfg = agent.cfg
    with torch.no_grad():
        y = target_q(r, agent.critic_target(x2, agent.actor_target(x2)), cfg.gamma, cfg.clip_return)
    critic_loss = torch.mean(torch.square(y - agent.critic(x, u)))
    critic_grads = torch.autograd.grad(loss_scale * critic_loss, list(agent.critic.parameters()))
    pi = agent.actor(x)
    actor_loss = -torch.mean(agent.critic(x, pi)) + cfg.action_l2 * torch.mean(torch.square(pi / cfg.max_u))
    actor_grads = torch.autograd.grad(loss_scale * actor_loss, list(agent.actor.parameters()))
    return float(critic_loss.detach()), float(actor_loss.detach()), critic_grads, actor_grads


def batch_for(agent: DDPG, rng, n=256):
    d = agent.cfg
    b = {"o": rng.standard_normal((n, d.obs_dim)).astype(np.float32), "o2": rng.standard_normal((n, d.obs_dim)).astype(np.float32),
         "g": rng.standard_normal((n, 3)).astype(np.float32), "u": rng.uniform(-1, 1, (n, 4)).astype(np.float32),
         "r": -(rng.random(n) < 0.7).astype(np.float32)}
    return b, agent.inputs(b["o"], b["g"]), agent.inputs(b["o2"], b["g"]), torch.from_numpy(b["u"]), torch.from_numpy(b["r"])


def hand_written(agent: DDPG, x, x2, u, r, loss_scale: float):
    from kaoffline.rl.backprop import ddpg_losses_and_grads

    cfg = agent.cfg
    for w in agent.weights:   # the agent's own compute-dtype weights, recast after any edit above
        w.refresh()
    losses = ddpg_losses_and_grads(*agent.weights, x, x2, u, r, gamma=cfg.gamma, clip_return=cfg.clip_return,
                                   max_u=cfg.max_u, action_l2=cfg.action_l2, loss_scale=loss_scale)
    return (*losses, [p.grad for p in agent.critic.parameters()], [p.grad for p in agent.actor.parameters()])


@pytest.mark.parametrize("max_u", [1.0, 2.0])
def test_fp32_gradients_equal_autograd(max_u):
    agent = DDPG(DDPGConfig(obs_dim=25, max_u=max_u), seed=0)
    rng = np.random.default_rng(0)
    _, x, x2, u, r = batch_for(agent, rng)
    with torch.no_grad():   # targets unlike the main nets, so the target path is checked on its own
        for p in (*agent.actor_target.parameters(), *agent.critic_target.parameters()):
            p.add_(0.05 * torch.randn_like(p))
    ref = autograd_losses(agent, x, x2, u * max_u, r, loss_scale=2.0)
    got = hand_written(agent, x, x2, u * max_u, r, loss_scale=2.0)
    assert got[0] == pytest.approx(ref[0], rel=1e-5) and got[1] == pytest.approx(ref[1], rel=1e-5)
    for g, g_ref in zip(got[2] + got[3], ref[2] + ref[3]):
        assert g.dtype == torch.float32 and g.shape == g_ref.shape
        torch.testing.assert_close(g, g_ref, rtol=1e-4, atol=1e-6)


def test_bf16_gradients_point_the_same_way_as_fp32():
    """bf16 hidden products change each gradient by rounding only: every layer's gradient keeps a
    cosine similarity > 0.99 with the fp32 one, and the losses agree to 1%."""
    rng = np.random.default_rng(1)
    fp32, bf16 = DDPG(DDPGConfig(obs_dim=25), seed=0), DDPG(DDPGConfig(obs_dim=25, precision="bf16"), seed=0)
    _, x, x2, u, r = batch_for(fp32, rng)
    ref, got = hand_written(fp32, x, x2, u, r, 1.0), hand_written(bf16, x, x2, u, r, 1.0)
    assert got[0] == pytest.approx(ref[0], rel=0.01) and got[1] == pytest.approx(ref[1], rel=0.01)
    for g, g_ref in zip(got[2] + got[3], ref[2] + ref[3]):
        assert torch.nn.functional.cosine_similarity(g.flatten(), g_ref.flatten(), dim=0) > 0.99


def test_bf16_weights_follow_the_parameters():
    """The bf16 copies are recast for the main nets every update and for the targets at polyak."""
    agent = DDPG(DDPGConfig(obs_dim=25, precision="bf16"), seed=0)
    batch, *_ = batch_for(agent, np.random.default_rng(2))
    actor, critic, actor_target, _ = agent.weights
    before = actor_target._low[0].clone()
    agent.update(batch)
    at_second_update = agent.actor.net[2].weight.detach().clone()
    agent.update(batch)
    assert torch.equal(actor._low[2], at_second_update.to(torch.bfloat16))   # the weights this update used
    assert torch.equal(actor_target._low[0], before)          # targets untouched between polyak steps
    agent.update_targets()
    assert torch.equal(actor_target._low[0], agent.actor_target.net[0].weight.detach().to(torch.bfloat16))
    assert not torch.equal(actor_target._low[0], before)
