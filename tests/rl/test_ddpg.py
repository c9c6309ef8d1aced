import numpy as np
import torch

from kaoffline.rl import DDPG, DDPGConfig, Normalizer, target_q


def test_target_is_clipped_to_the_return_range_and_never_masked():
    gamma = 0.98
    r = torch.tensor([0.0, -1.0, -1.0, 0.0])
    q_next = torch.tensor([5.0, -10.0, -100.0, -3.0])
    y = target_q(r, q_next, gamma)
    assert torch.allclose(y, torch.tensor([0.0, -1.0 - 9.8, -1 / (1 - gamma), -2.94]))
    # bootstraps on the last step too: there is no done argument to mask with
    assert y[3] < 0


def test_update_bootstraps_through_the_time_limit():
    """The target uses Q'(o2) on every transition, last steps included: with r = 0 and a critic
    target that outputs a constant c < 0, the critic is pulled towards gamma * c, not 0."""
    agent = DDPG(DDPGConfig(obs_dim=4), seed=0)
    with torch.no_grad():
        last = agent.critic_target.net[-1]
        last.weight.zero_()
        last.bias.fill_(-10.0)
    rng = np.random.default_rng(0)
    batch = {
        "o": rng.standard_normal((256, 4)).astype(np.float32),
        "o2": rng.standard_normal((256, 4)).astype(np.float32),
        "g": rng.standard_normal((256, 3)).astype(np.float32),
        "u": rng.uniform(-1, 1, (256, 4)).astype(np.float32),
        "r": np.zeros(256, np.float32),
    }
    for _ in range(300):
        agent.update(batch)
    q = agent.critic(agent.inputs(batch["o"], batch["g"]), torch.from_numpy(batch["u"])).detach().numpy()
    assert abs(q.mean() - 0.98 * -10.0) < 0.5


def test_normaliser_statistics_and_clipping():
    n = Normalizer(3, eps=0.01, clip_obs=200.0, clip_norm=5.0)
    rng = np.random.default_rng(0)
    x = rng.normal([1.0, -2.0, 0.0], [2.0, 0.5, 0.0], size=(20000, 3))
    n.update(x[:10000])
    n.update(x[10000:])
    np.testing.assert_allclose(n.mean, x.mean(axis=0), atol=1e-4)
    np.testing.assert_allclose(n.std[:2], x.std(axis=0)[:2], rtol=1e-3)
    assert n.std[2] == np.float32(0.01)  # the std floor
    z = n.normalize(np.array([[1e6, -2.0, 1.0]]))
    assert z[0, 0] == 5.0 and abs(z[0, 1]) < 1e-2 and z[0, 2] == 5.0  # clipped to +-5
    m = Normalizer(1)
    m.update(np.array([[1e6], [-1e6]]))  # raw values clipped to +-200 first
    assert m.sumsq[0] == 2 * 200.0**2


def test_polyak_update():
    agent = DDPG(DDPGConfig(obs_dim=4, polyak=0.95))
    with torch.no_grad():
        for p in agent.actor.parameters():
            p.add_(1.0)
    before = [p.clone() for p in agent.actor_target.parameters()]
    agent.update_targets()
    for b, p, t in zip(before, agent.actor.parameters(), agent.actor_target.parameters()):
        assert torch.allclose(t, 0.95 * b + 0.05 * p)


def test_inputs_are_the_normalisers_outputs_bit_for_bit():
    agent = DDPG(DDPGConfig(obs_dim=4), seed=0)
    rng = np.random.default_rng(1)
    agent.o_norm.update(rng.normal(3.0, 2.0, (500, 4)))
    agent.g_norm.update(rng.normal(-1.0, 0.1, (500, 3)))
    batch = {
        "o": rng.normal(3.0, 50.0, (64, 4)).astype(np.float32),
        "o2": rng.normal(3.0, 500.0, (64, 4)).astype(np.float32),
        "g": rng.normal(-1.0, 1.0, (64, 3)).astype(np.float32),
    }
    x, x2 = agent.batch_inputs(batch)
    g = agent.g_norm.normalize(batch["g"])
    assert torch.equal(x, torch.from_numpy(np.concatenate([agent.o_norm.normalize(batch["o"]), g], axis=1)))
    assert torch.equal(x2, torch.from_numpy(np.concatenate([agent.o_norm.normalize(batch["o2"]), g], axis=1)))
    assert torch.equal(agent.inputs(batch["o"], batch["g"]), x)
    assert x2.abs().max() == 5.0  # clipped to +-clip_norm
