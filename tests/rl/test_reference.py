"""The training loop against the reference DDPG+HER (openai/baselines `baselines/her/`, commit
ea25b9e), each test on a number worked out independently of the package: the reference's
formula, a hand-worked case, or plain torch autograd.

Reference lines cited as `ddpg.py:149` etc. are in `baselines/her/` of openai/baselines;
`mpi_adam.py` is `baselines/common/mpi_adam.py`.
"""

import copy
import math

import numpy as np
import pytest
import torch

from kaoffline.collect.rollout import episode_seeds
from kaoffline.policies.trained import TrainedPolicy
from kaoffline.rl import DDPG, DDPGConfig, PolicyTrainConfig, Trainer

POLYAK = 0.95  # experiment/config.py:27
NOISE_EPS = 0.2  # experiment/config.py:41
RANDOM_EPS = 0.3  # experiment/config.py:40
REPLAY_K = 4  # experiment/config.py:44 -> future_p = 1 - 1/(1+k) = 0.8 (her_sampler.py:15)
GAMMA = 0.98
T = 50  # Fetch episode length


def tiny(out, **kw):
    base = dict(
        env_id="FetchReach-v4",
        out=str(out),
        epochs=1,
        cycles=3,
        batches=4,
        episodes_per_worker=2,
        test_episodes=2,
        seed=3,
        precision="fp32",
        rollout_procs=1,
    )
    return PolicyTrainConfig(**{**base, **kw})


def _flat(module: torch.nn.Module) -> torch.Tensor:
    return torch.cat([p.detach().flatten() for p in module.parameters()]).clone()


def _random_batch(rng, n=256, obs_dim=10):
    return {
        "o": rng.standard_normal((n, obs_dim)).astype(np.float32),
        "o2": rng.standard_normal((n, obs_dim)).astype(np.float32),
        "g": rng.standard_normal((n, 3)).astype(np.float32),
        "u": rng.uniform(-1, 1, (n, 4)).astype(np.float32),
        "r": -(rng.random(n) < 0.5).astype(np.float32),
    }


# -- one recorded epoch, shared by tests 1, 3 and 4 ---------------------------------------------------
@pytest.fixture(scope="module")
def epoch(tmp_path_factory):
    """One epoch of cycles=3 x batches=4 on FetchReach, every store / update / polyak / rollout
    recorded with the targets and the normalisers' counts at that moment."""
    t = Trainer(tiny(tmp_path_factory.mktemp("ref") / "run"))
    agent, events, rollouts = t.agent, [], []

    def snapshot():
        return (
            _flat(agent.actor_target),
            _flat(agent.critic_target),
            agent.o_norm.count,
            agent.g_norm.count,
            agent.o_norm.mean.copy(),
            agent.g_norm.mean.copy(),
        )

    def wrap(name, fn):
        def wrapped(*args, **kw):
            before = snapshot()
            out = fn(*args, **kw)
            events.append((name, before, snapshot()))
            return out

        return wrapped

    store, collect = t.store, t.collect_episodes
    t.store = wrap("store", store)
    agent.update = wrap("update", agent.update)
    agent.update_targets = wrap("polyak", agent.update_targets)

    def recorded_collect(n, explore, first_index, stream):
        eps = collect(n, explore, first_index, stream)
        rollouts.append(dict(n=n, explore=explore, first_index=first_index, stream=stream, episodes=eps))
        events.append(("collect", None, None))
        return eps

    t.collect_episodes = recorded_collect
    t.run_epoch()
    t.store, t.collect_episodes = store, collect
    try:
        yield t, events, rollouts
    finally:
        t.close()


# -- 1. polyak once per cycle -------------------------------------------------------------------------
def test_targets_move_once_per_cycle_after_its_batches(epoch):
    """her.py:41-46 (`train`): per cycle, generate_rollouts, store_episode, n_batches x train(),
    then ONE update_target_net(). The targets must not move inside train() (ddpg.py:290-295 only
    steps the main nets' Adam)."""
    t, events, _ = epoch
    cfg = t.cfg
    names = [e[0] for e in events]
    per_cycle = ["collect", "store"] + ["update"] * cfg.batches + ["polyak"]
    assert names == per_cycle * cfg.cycles + ["collect"]  # the last: the test rollouts
    assert names.count("polyak") == 3 and names.count("update") == 12
    for name, before, after in events:
        if name == "update":  # the targets are bit-for-bit unchanged by an optimisation step
            assert torch.equal(before[0], after[0]) and torch.equal(before[1], after[1])
        if name == "polyak":
            assert not torch.equal(before[0], after[0]) and not torch.equal(before[1], after[1])


def test_polyak_step_is_095_target_plus_005_main_for_every_parameter():
    """ddpg.py:398-399: target <- polyak * target + (1 - polyak) * main, polyak 0.95, on every
    variable of both target networks; worked out here on copies."""
    agent = DDPG(DDPGConfig(obs_dim=10, precision="fp32"), seed=1)
    batch = _random_batch(np.random.default_rng(0))
    for _ in range(3):
        agent.update(batch)  # the main nets move away from the targets
    pairs = [(agent.actor, agent.actor_target), (agent.critic, agent.critic_target)]
    old = [
        (
            {n: p.detach().clone() for n, p in net.named_parameters()},
            {n: p.detach().clone() for n, p in tgt.named_parameters()},
        )
        for net, tgt in pairs
    ]
    agent.update_targets()
    n_checked = 0
    for (net, tgt), (main0, tgt0) in zip(pairs, old):
        assert set(main0) == {n for n, _ in tgt.named_parameters()}
        for name, p in tgt.named_parameters():
            assert (main0[name] - tgt0[name]).abs().max() > 1e-4  # there was something to average
            expect = (POLYAK * tgt0[name].double() + (1 - POLYAK) * main0[name].double()).float()
            torch.testing.assert_close(p.detach(), expect, rtol=1e-6, atol=1e-7)
            torch.testing.assert_close(dict(net.named_parameters())[name].detach(), main0[name], rtol=0, atol=0)
            n_checked += 1
    assert n_checked == 16  # 4 linear layers x (weight, bias) x (actor, critic)


# -- 2. exploration -----------------------------------------------------------------------------------
def _constant_policy(u0: np.ndarray, max_u: float, obs_dim: int = 10, **kw) -> TrainedPolicy:
    """A policy whose deterministic action is u0 for every input: zero weights, output bias atanh(u0 / max_u)."""
    h = 8
    tensors = {
        "actor.0.weight": np.zeros((h, obs_dim + 3), np.float32),
        "actor.0.bias": np.zeros(h, np.float32),
        "actor.1.weight": np.zeros((4, h), np.float32),
        "actor.1.bias": np.arctanh(u0 / max_u).astype(np.float32),
        "o_mean": np.zeros(obs_dim, np.float32),
        "o_std": np.ones(obs_dim, np.float32),
        "g_mean": np.zeros(3, np.float32),
        "g_std": np.ones(3, np.float32),
    }
    return TrainedPolicy(tensors, {"max_u": max_u}, **kw)


def _normal_cdf(x, sd):
    return 0.5 * (1.0 + np.vectorize(math.erf)(np.asarray(x) / (sd * math.sqrt(2.0))))


def _ks(sample: np.ndarray, cdf) -> float:
    x = np.sort(sample)
    f = cdf(x)
    n = len(x)
    return float(max(np.max(np.arange(1, n + 1) / n - f), np.max(f - np.arange(n) / n)))


@pytest.mark.parametrize("max_u", [1.0, 2.0])
def test_exploration_is_the_reference_mixture(max_u):
    """ddpg.py:146-149 (`get_actions`): u = pi + noise_eps * max_u * N(0, 1); clip to +-max_u; then
    each ROW (binomial per row, all action dims together) is replaced with prob. random_eps by
    U(-max_u, max_u)^4 (`_random_action`, ddpg.py:109-110).

    The rows are drawn as the rollouts draw them: one generator per episode (`episode_seeds`), one
    `act_batch` call per step. Random rows are told apart exactly by coupling: the same generators
    drive a second policy whose deterministic action is shifted by `delta`; a Gaussian row moves
    by delta, a uniform row does not move at all (its draw does not depend on pi)."""
    n_episodes, steps = 200, 100
    u0 = np.array([0.0, 0.5, -0.3, 0.9], np.float32) * max_u
    delta = np.float32(0.05 * max_u)
    obs = [{"observation": np.zeros(10, np.float32), "desired_goal": np.zeros(3, np.float32)}] * n_episodes

    def draw(u_det):
        policy = _constant_policy(u_det, max_u, noise_std=NOISE_EPS, random_eps=RANDOM_EPS)
        np.testing.assert_allclose(policy.actions(np.zeros((1, 10)), np.zeros((1, 3)))[0], u_det, atol=1e-6)
        rngs = [episode_seeds(7, i)[1] for i in range(n_episodes)]
        return np.concatenate([policy.act_batch(obs, rngs) for _ in range(steps)])

    a, b = draw(u0), draw(u0 + delta)
    n = len(a)
    assert a.dtype == np.float32 and a.shape == (n, 4)
    assert (np.abs(a) <= max_u).all() and (np.abs(b) <= max_u).all()  # clipped to +-max_u

    # (i) the plain mixture's moments, no coupling: dim 0 (pi = 0) has mean 0 and variance
    # (1 - eps) * (noise_eps max_u)^2 + eps * max_u^2 / 3; E[x^4] = (1-eps) 3 s^4 + eps max_u^4 / 5
    s = NOISE_EPS * max_u
    var = (1 - RANDOM_EPS) * s**2 + RANDOM_EPS * max_u**2 / 3
    m4 = (1 - RANDOM_EPS) * 3 * s**4 + RANDOM_EPS * max_u**4 / 5
    x0 = a[:, 0].astype(np.float64)
    assert abs(x0.mean()) < 4.5 * math.sqrt(var / n)
    assert abs(np.mean(x0**2) - var) < 4.5 * math.sqrt((m4 - var**2) / n)

    # (ii) which rows are uniform: the whole row unmoved; no row is partly unmoved (except where a
    # Gaussian entry is clipped to the bound in both draws)
    same = a == b
    random_rows = same.all(axis=1)
    clipped_both = same & (np.abs(a) == max_u)
    partly = same.any(axis=1) & ~random_rows & ~(same == clipped_both).all(axis=1)
    assert not partly.any()
    share = random_rows.mean()
    assert abs(share - RANDOM_EPS) < 4.5 * math.sqrt(RANDOM_EPS * (1 - RANDOM_EPS) / n)  # binomial CI

    # (iii) uniform rows: U(-max_u, max_u) in every dim (KS at alpha ~ 1e-4: 2.0 / sqrt(n))
    ur = a[random_rows].astype(np.float64)
    for d in range(4):
        assert _ks(ur[:, d], lambda x: (x + max_u) / (2 * max_u)) < 2.0 / math.sqrt(len(ur))
    assert abs(np.corrcoef(ur[:, 0], ur[:, 1])[0, 1]) < 4.5 / math.sqrt(len(ur))

    # (iv) Gaussian rows: a - pi ~ N(0, noise_eps * max_u) where not clipped; in dim 3
    # (pi = 0.9 max_u) the share clipped to +max_u is P(N > 0.1 max_u / s) = 1 - Phi(0.5)
    gr = a[~random_rows].astype(np.float64)
    m = len(gr)
    for d in (0, 2):  # pi = 0 and -0.3 max_u: clipping needs a 5 / 3.5 sigma draw
        z = gr[:, d] - u0[d]
        assert abs(z.mean()) < 4.5 * s / math.sqrt(m)
        assert abs(z.std() - s) < 4.5 * s / math.sqrt(2 * m)
    assert _ks(gr[:, 0] - u0[0], lambda x: _normal_cdf(x, s)) < 2.0 / math.sqrt(m)
    p_clip = 1.0 - 0.5 * (1.0 + math.erf(0.5 / math.sqrt(2.0)))  # 0.3085
    at_bound = np.mean(gr[:, 3] == max_u)
    assert abs(at_bound - p_clip) < 4.5 * math.sqrt(p_clip * (1 - p_clip) / m)
    assert (ur[:, 3] == max_u).sum() == 0  # a uniform draw never sits on the bound
    # deterministic when both are off (what test episodes use)
    det = _constant_policy(u0, max_u)
    np.testing.assert_array_equal(
        det.act_batch(obs[:5], [episode_seeds(7, i)[1] for i in range(5)]),
        np.broadcast_to(det.actions(np.zeros((1, 10)), np.zeros((1, 3))), (5, 4)),
    )


# -- 3. deterministic test episodes ---------------------------------------------------------------------
def test_test_episodes_are_the_actors_deterministic_actions(epoch):
    """The evaluator is a RolloutWorker with exploit=True and the main net (her.py:153-155,
    test_with_polyak False: experiment/config.py:38), so rollout.py:68-73 asks get_actions for
    noise_eps = random_eps = 0: u = pi(o, g) exactly (ddpg.py:146-149 add nothing)."""
    t, _, rollouts = epoch
    test = rollouts[-1]
    assert [r["explore"] for r in rollouts] == [True] * t.cfg.cycles + [False]
    assert len(test["episodes"]) == test["n"] > 0
    for e in test["episodes"]:
        with torch.no_grad():
            pi = t.agent.actor(t.agent.inputs(e["observation.state"], e["observation.desired_goal"])).numpy()
        np.testing.assert_allclose(e["action"], pi, rtol=0, atol=2e-5)
    # the same arguments again: the same episodes, bit for bit (and those of the epoch itself)
    again = [t.collect_episodes(test["n"], False, test["first_index"], test["stream"]) for _ in range(2)]
    for eps in again:
        for e, e0 in zip(eps, test["episodes"]):
            assert e.keys() == e0.keys()
            for k in e:
                np.testing.assert_array_equal(e[k], e0[k])
    # the comparison has power: exploring rollouts of the same agent are not the actor's actions
    e = t.collect_episodes(1, True, test["first_index"], test["stream"])[0]
    with torch.no_grad():
        pi = t.agent.actor(t.agent.inputs(e["observation.state"], e["observation.desired_goal"])).numpy()
    assert np.abs(e["action"] - pi).max() > 0.1


# -- 4. normaliser from HER samples of each new episode batch ---------------------------------------
def _goal_index_distribution(strategy: str, horizon: int) -> np.ndarray:
    """P(j) of the relabelled goal's index into ag: her_sampler.py:27-37 (future: t ~ U{0..T-1},
    offset = floor(U * (T - t)), j = t + 1 + offset, i.e. j ~ U{t+1..T}); `final`: j = T."""
    p = np.zeros(horizon + 1)
    if strategy == "final":
        p[horizon] = 1.0
        return p
    for t in range(horizon):
        p[t + 1 :] += 1.0 / horizon / (horizon - t)
    return p


def _constructed_episodes(n: int, obs_dim: int) -> dict[str, np.ndarray]:
    """Contract episodes: desired goal (10, 10, 10) throughout; ag[j] = (j, 0.5, -0.5 j); o[t] = (t, e, 0..)."""
    j = np.arange(T + 1, dtype=np.float32)
    ag = np.stack(np.broadcast_arrays(j, np.float32(0.5), -0.5 * j), axis=-1)[None].repeat(n, 0)
    o = np.zeros((n, T + 1, obs_dim), np.float32)
    o[..., 0] = j
    o[..., 1] = np.arange(n, dtype=np.float32)[:, None]
    return {
        "observation.state": o[:, :-1],
        "next.observation.state": o[:, 1:],
        "observation.achieved_goal": ag[:, :-1],
        "next.observation.achieved_goal": ag[:, 1:],
        "observation.desired_goal": np.full((n, T, 3), 10.0, np.float32),
        "action": np.zeros((n, T, 4), np.float32),
    }


@pytest.mark.parametrize("her", ["future", "final"])
def test_normaliser_is_updated_from_her_samples_of_each_stored_batch(tmp_path, her):
    """ddpg.py:225-240 (`store_episode`): num_normalizing_transitions = E * T
    (util.py:127-131), HER-sampled from the new episode batch alone, o_stats/g_stats updated with
    transitions['o'], transitions['g'] (relabelled goals). So the g mean is
    (1 - p) * g + p * E[ag[j]] with p = 0.8 and j as the sampler draws it."""
    t = Trainer(tiny(tmp_path / "run", her=her, replay_k=REPLAY_K))
    n_ep = 40
    ep = _constructed_episodes(n_ep, t.obs_dim)
    t.store(ep)
    n = n_ep * T
    assert t.agent.o_norm.count == n and t.agent.g_norm.count == n

    p = 1.0 - 1.0 / (1.0 + REPLAY_K)
    pj = _goal_index_distribution(her, T)
    j = np.arange(T + 1)
    for d, (ag_of_j, g_d) in enumerate([(j, 10.0), (np.full(T + 1, 0.5), 10.0), (-0.5 * j, 10.0)]):
        mean = (1 - p) * g_d + p * np.sum(pj * ag_of_j)
        m2 = (1 - p) * g_d**2 + p * np.sum(pj * ag_of_j**2)
        sd = math.sqrt(max(m2 - mean**2, 0.0))
        assert abs(t.agent.g_norm.mean[d] - mean) < 4.5 * sd / math.sqrt(n) + 1e-5, (d, t.agent.g_norm.mean[d], mean)
        assert abs(t.agent.g_norm.std[d] - sd) < 0.1 * sd
    if her == "future":  # by hand: E[j] = (3T + 1) / 4 = 37.75, g mean of dim 0 = 0.2 * 10 + 0.8 * 37.75
        assert abs(np.sum(pj * j) - 37.75) < 1e-12
    # o at t ~ U{0..T-1} (the o of the transition, not o2): mean (T-1)/2; dim 1 the episode index
    assert abs(t.agent.o_norm.mean[0] - (T - 1) / 2) < 4.5 * math.sqrt((T**2 - 1) / 12 / n)
    assert abs(t.agent.o_norm.mean[1] - (n_ep - 1) / 2) < 4.5 * math.sqrt((n_ep**2 - 1) / 12 / n)

    # a second batch adds exactly E' * T more, sampled from that batch only (its goal: (-10, -10, -10))
    ep2 = _constructed_episodes(10, t.obs_dim)
    ep2["observation.desired_goal"][:] = -10.0
    g_sum = t.agent.g_norm.sum.copy()
    t.store(ep2)
    assert t.agent.g_norm.count == n + 10 * T
    added_mean = (t.agent.g_norm.sum - g_sum) / (10 * T)
    mean1 = (1 - p) * -10.0 + p * np.sum(pj * np.arange(T + 1))
    m2 = (1 - p) * 100.0 + p * np.sum(pj * np.arange(T + 1) ** 2)
    assert abs(added_mean[0] - mean1) < 4.5 * math.sqrt(m2 - mean1**2) / math.sqrt(10 * T)

    # ddpg.py:290-295: train() (sample + update) never touches the statistics
    state = {k: copy.deepcopy(v.state_dict()) for k, v in (("o", t.agent.o_norm), ("g", t.agent.g_norm))}
    for _ in range(3):
        t.agent.update(t.sample())
    for k, norm in (("o", t.agent.o_norm), ("g", t.agent.g_norm)):
        for name, v in norm.state_dict().items():
            np.testing.assert_array_equal(v, state[k][name])


def test_normaliser_changes_only_when_episodes_are_stored(epoch):
    """Over a whole epoch: counts grow by E * T at each store (E = 2 episodes of T = 50), and
    nothing else (update, polyak) changes them."""
    t, events, _ = epoch
    e_t = t.cfg.workers * t.cfg.episodes_per_worker * T
    for name, before, after in events:
        if name == "store":
            assert after[2] - before[2] == e_t and after[3] - before[3] == e_t
        elif before is not None:
            assert after[2:4] == before[2:4]
            np.testing.assert_array_equal(after[4], before[4])
            np.testing.assert_array_equal(after[5], before[5])
    assert t.agent.o_norm.count == t.cfg.cycles * e_t


# -- 5. --workers N sums the workers' gradients -----------------------------------------------------
def _linears(net: torch.nn.Module):
    return [m for m in net.modules() if isinstance(m, torch.nn.Linear)]


def _mlp(params, x):
    """ReLU hidden layers, linear output (util.py:57-68 `nn`), on float64 copies of the weights."""
    for i, (w, b) in enumerate(params):
        x = x @ w.t() + b
        if i < len(params) - 1:
            x = torch.relu(x)
    return x


def _normalised(v, norm):
    """normalizer.py:72-77 after ddpg.py:119-120: clip to +-200, (v - mean) / std, clip to +-5."""
    return np.clip((np.clip(v, -200.0, 200.0) - norm.mean) / norm.std, -5.0, 5.0)


def test_workers_gradient_is_the_sum_of_the_per_worker_batch_gradients():
    """ddpg.py:356-389 per worker: y = clip(r + gamma Q'(o2, g, pi'(o2, g)), -1/(1-gamma), 0) with
    stop_gradient; Q loss mean((y - Q(o, g, u/max_u))^2); pi loss -mean(Q(o, g, pi/max_u)) +
    action_l2 mean((pi/max_u)^2), each a mean over that worker's 256 rows; Q grads w.r.t. the
    critic's variables, pi grads w.r.t. the actor's. Both optimisers are
    MpiAdam(scale_grad_by_procs=False) (ddpg.py:389-390), and mpi_adam.py:30-33 Allreduce-SUMs
    the local gradients and divides by the number of processes only when scale_grad_by_procs: the
    applied gradient is the SUM over workers. Here: `update(batch, loss_scale=N)` on N
    concatenated batches against the sum of N per-batch autograd gradients in float64."""
    n_workers, bs, obs_dim, max_u, action_l2 = 4, 256, 10, 1.0, 1.0
    agent = DDPG(DDPGConfig(obs_dim=obs_dim, precision="fp32", gamma=GAMMA, max_u=max_u, action_l2=action_l2), seed=2)
    rng = np.random.default_rng(5)
    agent.o_norm.update(rng.normal(0.5, 2.0, (1000, obs_dim)))
    agent.g_norm.update(rng.normal(-0.3, 0.5, (1000, 3)))
    with torch.no_grad():  # targets unlike the main nets; Q' ~ +0.5 so the upper clip at 0 is exercised
        for p in (*agent.actor_target.parameters(), *agent.critic_target.parameters()):
            p.add_(0.05 * torch.randn_like(p))
        _linears(agent.critic_target)[-1].bias.add_(0.5)
    n = n_workers * bs
    batch = {
        "o": rng.normal(0.5, 3.0, (n, obs_dim)).astype(np.float32),
        "o2": rng.normal(0.5, 3.0, (n, obs_dim)).astype(np.float32),
        "g": rng.normal(-0.3, 1.0, (n, 3)).astype(np.float32),
        "u": rng.uniform(-max_u, max_u, (n, 4)).astype(np.float32),
        "r": rng.choice(np.array([0.0, -1.0, -0.5, -60.0], np.float32), n, p=[0.4, 0.4, 0.15, 0.05]),
    }

    # the reference, on float64 copies of the networks as they are before the update
    def copies(net, grad):
        return [
            (
                lin.weight.detach().double().clone().requires_grad_(grad),
                lin.bias.detach().double().clone().requires_grad_(grad),
            )
            for lin in _linears(net)
        ]

    actor, critic = copies(agent.actor, True), copies(agent.critic, True)
    actor_t, critic_t = copies(agent.actor_target, False), copies(agent.critic_target, False)
    x = torch.from_numpy(
        np.concatenate([_normalised(batch["o"], agent.o_norm), _normalised(batch["g"], agent.g_norm)], 1)
    ).double()
    x2 = torch.from_numpy(
        np.concatenate([_normalised(batch["o2"], agent.o_norm), _normalised(batch["g"], agent.g_norm)], 1)
    ).double()
    u, r = torch.from_numpy(batch["u"]).double(), torch.from_numpy(batch["r"]).double()
    critic_grads = [torch.zeros_like(p) for layer in critic for p in layer]
    actor_grads = [torch.zeros_like(p) for layer in actor for p in layer]
    regions = np.zeros(3, int)
    for k in range(n_workers):
        rows = slice(k * bs, (k + 1) * bs)
        with torch.no_grad():
            pi2 = max_u * torch.tanh(_mlp(actor_t, x2[rows]))
            q2 = _mlp(critic_t, torch.cat([x2[rows], pi2 / max_u], 1))[:, 0]
            y_raw = r[rows] + GAMMA * q2
            y = torch.clamp(y_raw, -1.0 / (1.0 - GAMMA), 0.0)
            regions += [
                (y_raw > 0).sum().item(),
                ((y_raw <= 0) & (y_raw >= -50)).sum().item(),
                (y_raw < -50).sum().item(),
            ]
        q = _mlp(critic, torch.cat([x[rows], u[rows] / max_u], 1))[:, 0]
        q_loss = torch.mean(torch.square(y - q))
        pi = max_u * torch.tanh(_mlp(actor, x[rows]))
        q_pi = _mlp(critic, torch.cat([x[rows], pi / max_u], 1))[:, 0]
        pi_loss = -torch.mean(q_pi) + action_l2 * torch.mean(torch.square(pi / max_u))
        for acc, g in zip(critic_grads, torch.autograd.grad(q_loss, [p for layer in critic for p in layer])):
            acc += g
        for acc, g in zip(actor_grads, torch.autograd.grad(pi_loss, [p for layer in actor for p in layer])):
            acc += g
    assert (regions > 0).all(), regions  # both clips and the interior are exercised

    agent.update(batch, loss_scale=n_workers)
    got_critic = [p.grad for lin in _linears(agent.critic) for p in (lin.weight, lin.bias)]
    got_actor = [p.grad for lin in _linears(agent.actor) for p in (lin.weight, lin.bias)]
    for got, ref in zip(got_critic + got_actor, critic_grads + actor_grads):
        assert got.shape == ref.shape
        scale = ref.abs().max().item()
        torch.testing.assert_close(got.double(), ref, rtol=1e-4, atol=1e-5 * scale)


def test_adam_steps_are_mpi_adams():
    """mpi_adam.py:37-41, with the gradient the package applied (its `.grad`, checked above
    against autograd): t += 1; a = lr sqrt(1 - b2^t) / (1 - b1^t); m = b1 m + (1 - b1) g;
    v = b2 v + (1 - b2) g^2; theta -= a m / (sqrt(v) + eps), b1 0.9, b2 0.999, eps 1e-8, lr 1e-3
    (experiment/config.py:24-25)."""
    agent = DDPG(DDPGConfig(obs_dim=10, precision="fp32"), seed=0)
    rng = np.random.default_rng(0)
    params = [*agent.critic.parameters(), *agent.actor.parameters()]
    m = [torch.zeros_like(p, dtype=torch.float64) for p in params]
    v = [torch.zeros_like(p, dtype=torch.float64) for p in params]
    for t in range(1, 4):
        before = [p.detach().double().clone() for p in params]
        agent.update(_random_batch(rng))
        a = 1e-3 * math.sqrt(1 - 0.999**t) / (1 - 0.9**t)
        for i, p in enumerate(params):
            g = p.grad.double()
            m[i] = 0.9 * m[i] + 0.1 * g
            v[i] = 0.999 * v[i] + 0.001 * g * g
            torch.testing.assert_close(
                p.detach().double() - before[i], -a * m[i] / (v[i].sqrt() + 1e-8), rtol=0, atol=1e-7
            )
