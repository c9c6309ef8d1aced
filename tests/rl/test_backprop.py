"""The hand-written DDPG gradients (kaoffline.rl.backprop) against autograd on their specification (kaoffline.rl.losses)."""

import numpy as np
import pytest
import torch
from torch import nn

from kaoffline.cpu import BF16_ENV, describe
from kaoffline.rl import DDPG, DDPGConfig
from kaoffline.rl.backprop import MLPWeights, bf16_kernels
from kaoffline.rl.ddpg import xavier_init
from kaoffline.rl.losses import actor_loss, critic_loss


def autograd_losses(agent: DDPG, x, x2, u, r, loss_scale: float):
    """The losses of the reference DDPG+HER as kaoffline.rl.losses writes them, differentiated by
    autograd: the critic's gradient from the critic loss, the actor's from the actor loss through a
    fixed critic."""
    c_loss, a_loss = critic_loss(agent, x, x2, u, r), actor_loss(agent, x)
    critic_grads = torch.autograd.grad(loss_scale * c_loss, list(agent.critic.parameters()))
    actor_grads = torch.autograd.grad(loss_scale * a_loss, list(agent.actor.parameters()))
    return float(c_loss.detach()), float(a_loss.detach()), critic_grads, actor_grads


def batch_for(agent: DDPG, rng, n=256):
    d = agent.cfg
    b = {
        "o": rng.standard_normal((n, d.obs_dim)).astype(np.float32),
        "o2": rng.standard_normal((n, d.obs_dim)).astype(np.float32),
        "g": rng.standard_normal((n, 3)).astype(np.float32),
        "u": rng.uniform(-1, 1, (n, 4)).astype(np.float32),
        "r": -(rng.random(n) < 0.7).astype(np.float32),
    }
    return (
        b,
        agent.inputs(b["o"], b["g"]),
        agent.inputs(b["o2"], b["g"]),
        torch.from_numpy(b["u"]),
        torch.from_numpy(b["r"]),
    )


def hand_written(agent: DDPG, x, x2, u, r, loss_scale: float):
    for w in agent.weights:  # the agent's own compute-dtype weights, recast after any edit above
        w.refresh()
    losses = agent.losses_and_grads(x, x2, u, r, loss_scale)  # ddpg_losses_and_grads at its settings
    return (*losses, [p.grad for p in agent.critic.parameters()], [p.grad for p in agent.actor.parameters()])


@pytest.mark.parametrize("max_u", [1.0, 2.0])
def test_fp32_gradients_equal_autograd(max_u):
    agent = DDPG(DDPGConfig(obs_dim=25, max_u=max_u), seed=0)
    rng = np.random.default_rng(0)
    _, x, x2, u, r = batch_for(agent, rng)
    with torch.no_grad():  # targets unlike the main nets, so the target path is checked on its own
        for p in (*agent.actor_target.parameters(), *agent.critic_target.parameters()):
            p.add_(0.05 * torch.randn_like(p))
    ref = autograd_losses(agent, x, x2, u * max_u, r, loss_scale=2.0)
    got = hand_written(agent, x, x2, u * max_u, r, loss_scale=2.0)
    assert got[0] == pytest.approx(ref[0], rel=1e-5) and got[1] == pytest.approx(ref[1], rel=1e-5)
    for g, g_ref in zip(got[2] + got[3], ref[2] + ref[3]):
        assert g.dtype == torch.float32 and g.shape == g_ref.shape
        torch.testing.assert_close(g, g_ref, rtol=1e-4, atol=1e-6)


# The two bf16 paths: the CPU's bf16 units where it has them, the software path everywhere (the
# path an AVX2 machine takes; KAOFFLINE_BF16=software forces it where bf16 is native).
NATIVE = bf16_kernels() == "native"
needs_native = pytest.mark.skipif(
    not NATIVE,
    reason=f"needs a CPU with AMX or AVX512-BF16 that oneDNN may use, to compare against; this one: {describe()} "
    "(the software path's own tests run everywhere)",
)
KERNELS = ["software", pytest.param("native", marks=needs_native)]


@pytest.fixture
def kernels(request, monkeypatch):
    if request.param == "software":
        monkeypatch.setenv(BF16_ENV, "software")
    else:
        monkeypatch.delenv(BF16_ENV, raising=False)
    assert bf16_kernels() == request.param
    return request.param


@pytest.mark.parametrize("kernels", KERNELS, indirect=True)
def test_bf16_gradients_point_the_same_way_as_fp32(kernels):
    """bf16 hidden products change each gradient by rounding only: every layer's gradient keeps a
    cosine similarity > 0.99 with the fp32 one, and the losses agree to 1%."""
    rng = np.random.default_rng(1)
    fp32, bf16 = DDPG(DDPGConfig(obs_dim=25), seed=0), DDPG(DDPGConfig(obs_dim=25, precision="bf16"), seed=0)
    assert bf16.weights.actor.kernels == kernels
    _, x, x2, u, r = batch_for(fp32, rng)
    ref, got = hand_written(fp32, x, x2, u, r, 1.0), hand_written(bf16, x, x2, u, r, 1.0)
    assert got[0] == pytest.approx(ref[0], rel=0.01) and got[1] == pytest.approx(ref[1], rel=0.01)
    for g, g_ref in zip(got[2] + got[3], ref[2] + ref[3]):
        assert torch.nn.functional.cosine_similarity(g.flatten(), g_ref.flatten(), dim=0) > 0.99


@pytest.mark.parametrize("kernels", KERNELS, indirect=True)
def test_bf16_weights_follow_the_parameters(kernels):
    """The bf16 copies are recast for the main nets every update and for the targets at polyak."""
    agent = DDPG(DDPGConfig(obs_dim=25, precision="bf16"), seed=0)
    batch, *_ = batch_for(agent, np.random.default_rng(2))
    actor, critic, actor_target, _ = agent.weights
    before = actor_target._low[0].clone()
    agent.update(batch)
    at_second_update = agent.actor.net[2].weight.detach().clone()
    agent.update(batch)
    assert torch.equal(
        actor._low[2].to(torch.bfloat16), at_second_update.to(torch.bfloat16)
    )  # the weights this update used
    assert torch.equal(actor._low[2].float(), at_second_update.to(torch.bfloat16).float())  # and only bf16 values
    assert torch.equal(actor_target._low[0], before)  # targets untouched between polyak steps
    agent.update_targets()
    assert torch.equal(
        actor_target._low[0].to(torch.bfloat16), agent.actor_target.net[0].weight.detach().to(torch.bfloat16)
    )
    assert not torch.equal(actor_target._low[0], before)


def hand_worked_net() -> nn.Sequential:
    """2 -> 2 -> 1, ReLU: the weights of the hand-worked case below."""
    net = nn.Sequential(nn.Linear(2, 2), nn.ReLU(), nn.Linear(2, 1))
    with torch.no_grad():
        net[0].weight.copy_(torch.tensor([[1 + 3 * 2**-9, 2**-8], [1.0, -1.0]]))
        net[0].bias.copy_(torch.tensor([0.0, 0.5]))
        net[2].weight.copy_(torch.tensor([[2 + 2**-10, 5.0]]))
        net[2].bias.copy_(torch.tensor([0.25]))
    return net


@pytest.mark.parametrize("kernels", KERNELS, indirect=True)
def test_bf16_arithmetic_on_a_hand_worked_case(kernels):
    """bf16 near 1 is spaced 2^-7, near 2 2^-6; rounding is to nearest, ties to even.

    Input x = (1 + 2^-9, 3) rounds to (1, 3); W0[0, 0] = 1 + 3 * 2^-9 rounds up to 1 + 2^-7;
    2^-8, -1, 1 and the biases are bf16 values already.
    h1 = 1 * (1 + 2^-7) + 3 * 2^-8 + 0 = 1 + 5 * 2^-8 (exact in fp32), a tie between 1 + 2 * 2^-7
       and 1 + 3 * 2^-7: to even, 1 + 2^-6 = 1.015625 (rounding the fp32 product of the unrounded
       operands, 1.0195..., would give 1.0234375 instead).
    h2 = relu(1 - 3 + 0.5) = 0.
    The output layer is fp32, unrounded: (2 + 2^-10) * 1.015625 + 0.25 = 2.28125 + 65 * 2^-16.
    Backward from d(out) = 1: the output layer's gradients (h1, h2) and 1, in fp32; into the hidden
    layer through the bf16 copy of W1, 2 + 2^-10 -> 2: d = (2, 5), times relu' (1, 0) = (2, 0);
    dW0 = d x^T with the rounded x = [[2, 6], [0, 0]], db0 = (2, 0); d(input) = d W0 with the
    rounded W0 = (2 (1 + 2^-7), 2 * 2^-8) = (2.015625, 2^-7)."""
    net = hand_worked_net()
    w = MLPWeights(net, torch.bfloat16)
    assert w.kernels == kernels
    out, hs = w.forward(torch.tensor([[1 + 2**-9, 3.0]]))
    assert hs[1].float().tolist() == [[1.015625, 0.0]]
    assert out.dtype == torch.float32 and out.item() == 2.28125 + 65 * 2**-16
    d_in = w.backward(torch.ones(1, 1), hs, input_cols=slice(None))
    assert net[2].weight.grad.tolist() == [[1.015625, 0.0]] and net[2].bias.grad.tolist() == [1.0]
    assert net[0].weight.grad.tolist() == [[2.0, 6.0], [0.0, 0.0]] and net[0].bias.grad.tolist() == [2.0, 0.0]
    assert d_in.dtype == torch.float32 and d_in.tolist() == [[2.015625, 2**-7]]


def bf16_ulp(v: torch.Tensor) -> torch.Tensor:
    """The spacing of bf16 values at |v| (8 significant bits): 2^(floor(log2 |v|) - 7)."""
    return torch.exp2(torch.floor(torch.log2(v.abs().clamp_min(2.0**-126))) - 7)


@needs_native
def test_software_bf16_matches_native_up_to_the_order_of_the_sums(monkeypatch):
    """One hidden layer and its backward, native against software on the same operands. Each output
    is a sum of K products that are exact in fp32 (bf16 x bf16), plus the bias: two orders of
    that fp32 sum differ by at most 2 (K + 1) u sum|terms| (u = 2^-24, each order's error at most
    (K + 1) u sum|terms|); rounding the two to bf16 adds at most one bf16 spacing."""
    net = nn.Sequential(nn.Linear(64, 256), nn.ReLU(), nn.Linear(256, 1))
    xavier_init(net)
    x = torch.randn(512, 64)
    native = MLPWeights(net, torch.bfloat16, kernels="native")
    software = MLPWeights(net, torch.bfloat16, kernels="software")
    (_, hn), (_, hs) = native.forward(x), software.forward(x)
    assert torch.equal(hn[0].float(), hs[0])  # the rounded input: one rounding, no sum
    W, b, xr = software._low[0], software._low[1], hs[0]
    terms = (xr.abs() @ W.abs().t()) + b.abs()
    bound = 2 * (x.shape[1] + 1) * 2.0**-24 * terms + bf16_ulp(torch.maximum(hn[1].float().abs(), hs[1].abs()))
    assert ((hn[1].float() - hs[1]).abs() <= bound).all()
    # the backward's first product: d (512 x 1) times W1, one product each, so the same bits
    d = torch.randn(512, 1)
    gn, gs = native.backward(d, hn, input_cols=slice(None)), software.backward(d, hs, input_cols=slice(None))
    assert gn.shape == gs.shape == (512, 64)
    # d(input) = round(relu'(.) round(d W1)) W0: the same K-term bound over 256 hidden units (where the
    # two forward passes agree on which units are active)
    same_active = ((hn[1].float() > 0) == (hs[1] > 0)).all(1)
    d_hidden = software._round(d * software._low[2]) * (hs[1] > 0)
    bound = 2 * 257 * 2.0**-24 * (d_hidden.abs() @ W.abs()) + bf16_ulp(torch.maximum(gn.abs(), gs.abs()))
    assert same_active.float().mean() > 0.9
    assert ((gn - gs).abs()[same_active] <= bound[same_active]).all()
