"""The offline objectives (kaoffline.rl.objectives): each against a hand-worked minibatch, the fast
TD3+BC path against its autograd specification (kaoffline.rl.losses), a tiny learning test, and
the refusals of `ka train policy --objective`."""

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import ka

from kaoffline.rl import DDPG, DDPGConfig, PolicyTrainConfig, Trainer
from kaoffline.rl.config import TrainError
from kaoffline.rl.losses import actor_loss, best_advantage_filter, critic_loss, smoothed_target_action
from kaoffline.rl.objectives import OBJECTIVE_NAMES, objective
from kaoffline.rl.objectives.wgcsl import AdvantageFilter, steps_to_goal

GAMMA = 0.98


def constant_critic(critic, q: float) -> None:
    with torch.no_grad():
        critic.net[-1].weight.zero_()
        critic.net[-1].bias.fill_(q)


def constant_agent(pi_scaled: float, q: float) -> DDPG:
    """An agent whose actor outputs max_u * pi_scaled and whose critic (and targets) output q for
    every input: zero output-layer weights, the output biases set."""
    agent = DDPG(DDPGConfig(obs_dim=10, gamma=GAMMA), seed=0)
    with torch.no_grad():
        for actor in (agent.actor, agent.actor_target):
            actor.net[-2].weight.zero_()
            actor.net[-2].bias.fill_(math.atanh(pi_scaled))
    for critic in (agent.critic, agent.critic_target):
        constant_critic(critic, q)
    for w in agent.weights:
        w.refresh()
    return agent


def constant_state(name: str, agent: DDPG, q: float):
    """The objective's state for `agent`, with any critic of its own (TD3's twin) output q too."""
    state = objective(name).new_state(Settings, agent)
    for critic in (getattr(state, "critic", None), getattr(state, "critic_target", None)):
        if critic is not None:
            constant_critic(critic, q)
    return state


def hand_batch() -> dict:
    """Two rows: actions (1, 0, 0.5, -1) and (0.5, 0.5, 0.5, 0.5), rewards 0 and -1; the first row's
    goal relabelled from ag[5] at t = 2 (dt 3), the second its episode's own goal at t = 40 (dt 10)."""
    rng = np.random.default_rng(0)
    return {
        "o": rng.standard_normal((2, 10)).astype(np.float32),
        "o2": rng.standard_normal((2, 10)).astype(np.float32),
        "g": rng.standard_normal((2, 3)).astype(np.float32),
        "u": np.array([[1, 0, 0.5, -1], [0.5, 0.5, 0.5, 0.5]], np.float32),
        "r": np.array([0, -1], np.float32),
        "t": np.array([2, 40]),
        "goal_t": np.array([5, -1]),
        "horizon": 50,
    }


class Settings:
    bc_alpha, wgcsl_beta, wgcsl_clip, wgcsl_filter, wgcsl_filter_step = 2.5, 1.0, 10.0, 0.0, 0.01


# pi / max_u = 0.5 and Q = -2 everywhere. The critic's target y = r + 0.98 * (-2) = r - 1.96 (inside
# [-50, 0]), so its loss is mean((r - 1.96 + 2)^2) = ((0.04)^2 + (-0.96)^2) / 2 = 0.4616. Squared
# action errors (0.5 - u)^2 per row: (0.25, 0.25, 0, 2.25) -> mean 0.6875; row 2: 0.
HAND = {
    # -Q + action_l2 * 0.5^2 = 2 + 0.25
    "ddpg": (0.4616, 2.25),
    # lambda = 2.5 / |-2| = 1.25: -1.25 * (-2) + 0.25 + the BC term (0.6875 + 0) / 2 = 2.5 + 0.25 + 0.34375
    "td3bc": (0.4616, 3.09375),
    # both critics -2: y = r + 0.98 * min(-2, -2), td3bc's losses (the first update steps the actor)
    "td3bc-twin": (0.4616, 3.09375),
    # no critic; (0.6875 + 0) / 2
    "gcsl": (float("nan"), 0.34375),
    # A = Q(s, a) - Q(s, pi) = 0, so the weight is 0.98^dt: (0.98^3 * 0.6875 + 0.98^10 * 0) / 2
    "wgcsl": (0.4616, 0.98**3 * 0.6875 / 2),
}


@pytest.mark.parametrize("name", OBJECTIVE_NAMES)
def test_each_objective_on_a_hand_worked_minibatch(name):
    agent = constant_agent(0.5, -2.0)
    critic, actor = objective(name).update(agent, hand_batch(), Settings, 1.0, constant_state(name, agent, -2.0))
    want_critic, want_actor = HAND[name]
    assert actor == pytest.approx(want_actor, rel=1e-5)
    assert (math.isnan(critic) and math.isnan(want_critic)) or critic == pytest.approx(want_critic, rel=1e-5)


def test_td3bc_without_the_action_penalty_is_td3bc_s_own_actor_loss():
    """--action-l2 0: -lambda Q + the BC term alone (Fujimoto & Gu 2021, eq. 3): 2.5 + 0.34375."""
    agent = constant_agent(0.5, -2.0)
    agent.cfg.action_l2 = 0.0
    critic, actor = objective("td3bc").update(agent, hand_batch(), Settings, loss_scale=1.0)
    assert (critic, actor) == (pytest.approx(0.4616, rel=1e-5), pytest.approx(2.84375, rel=1e-5))


def test_td3bc_twin_targets_the_smaller_target_critic_and_steps_the_actor_every_second_update():
    """Second target critic -3: y = r + 0.98 * (-3) = r - 2.94 against Q1 = -2, so the first
    critic's loss is ((0 - 0.94)^2 + (-1 - 0.94)^2) / 2 = 2.3236."""
    agent = constant_agent(0.5, -2.0)
    state = constant_state("td3bc-twin", agent, -2.0)
    constant_critic(state.critic_target, -3.0)
    critic, actor = objective("td3bc-twin").update(agent, hand_batch(), Settings, 1.0, state)
    assert (critic, actor) == (pytest.approx(2.3236, rel=1e-5), pytest.approx(3.09375, rel=1e-5))
    actor_after_one = [p.clone() for p in agent.actor.parameters()]
    q2_after_one = [p.clone() for p in state.critic.parameters()]
    critic2, actor2 = objective("td3bc-twin").update(agent, hand_batch(), Settings, 1.0, state)
    assert all(torch.equal(a, b) for a, b in zip(actor_after_one, agent.actor.parameters()))  # update 2: no actor step
    assert not all(torch.equal(a, b) for a, b in zip(q2_after_one, state.critic.parameters()))  # the twin learns
    assert actor2 == actor and state.updates == 2


def test_td3_s_smoothed_target_action_clips_the_noise_then_the_action():
    a, noise = torch.tensor([0.9, -0.9, 0.0, 0.3]), torch.tensor([0.6, -0.1, -0.7, 0.1])
    # noise clipped to (0.5, -0.1, -0.5, 0.1): a + it = (1.4, -1.0, -0.5, 0.4), then within [-1, 1]
    got = smoothed_target_action(a, noise, clip=0.5, max_u=1.0)
    assert got.tolist() == pytest.approx([1.0, -1.0, -0.5, 0.4])
    # max_u 2 scales both clips: the noise to 1.0, the action to 2
    assert smoothed_target_action(2 * a, 2 * noise, clip=0.5, max_u=2.0).tolist() == pytest.approx(
        [2.0, -2.0, -1.0, 0.8]
    )


def test_the_twin_critics_start_apart_and_leave_the_global_torch_stream_alone():
    agent = DDPG(DDPGConfig(obs_dim=10), seed=0)
    torch.manual_seed(5)
    want = torch.rand(3)
    torch.manual_seed(5)
    state = objective("td3bc-twin").new_state(Settings, agent)
    assert torch.equal(torch.rand(3), want)
    first, twin = agent.critic.net[0].weight, state.critic.net[0].weight
    assert first.shape == twin.shape and not torch.equal(first, twin)
    assert torch.equal(state.critic_target.net[0].weight, twin)


def test_the_best_advantage_filter_weighs_rows_below_the_threshold_0_05():
    adv = torch.tensor([-1.0, 0.0, 0.5, 2.0])
    assert best_advantage_filter(adv, 0.5).tolist() == pytest.approx([0.05, 0.05, 1.0, 1.0])


def test_the_filter_threshold_is_a_rising_percentile_of_a_ring_of_recent_advantages():
    f = AdvantageFilter(cap=50, step=20, size=8)
    # update 1: N = 20 of (0, 1, 2, 3, 4): position 0.2 * 4 = 0.8 -> 0.8
    assert f.threshold(np.arange(5.0)) == pytest.approx(0.8)
    # update 2: N = 40; the ring holds 8: 5, 6, 7 fill it, 8, 9 overwrite 0, 1 -> (2, ..., 9),
    # position 0.4 * 7 = 2.8 -> 4.8
    assert f.threshold(np.arange(5.0, 10.0)) == pytest.approx(4.8)
    # update 3: N = min(60, 50) = 50; 10 overwrites 2 -> (3, ..., 10), the median 6.5
    assert f.threshold(np.array([10.0])) == pytest.approx(6.5)
    assert (f.stored, f.next, f.updates) == (8, 3, 3)


def test_wgcsl_with_the_filter_above_every_advantage_weighs_each_row_0_05():
    """The hand-worked batch has A = 0 on both rows; a queue of 1s puts the median at 1 > 0."""

    class Filtered(Settings):
        wgcsl_filter, wgcsl_filter_step = 50.0, 50.0

    state = objective("wgcsl").new_state(Filtered)
    state.queue[:] = 1.0
    state.seen = len(state.queue)
    critic, actor = objective("wgcsl").update(constant_agent(0.5, -2.0), hand_batch(), Filtered, 1.0, state)
    assert (critic, actor) == (pytest.approx(0.4616, rel=1e-5), pytest.approx(0.05 * HAND["wgcsl"][1], rel=1e-5))
    assert objective("wgcsl").new_state(Settings) is None  # --wgcsl-filter 0: no filter (HAND's case)


def test_every_registered_objective_has_a_hand_worked_case():
    assert set(HAND) == set(OBJECTIVE_NAMES)


def test_steps_to_the_goal_of_each_row():
    batch = {"t": np.array([0, 7, 49, 3]), "goal_t": np.array([1, 50, -1, -1])}
    assert steps_to_goal(batch, 50).tolist() == [1, 43, 1, 47]


def test_gcsl_leaves_the_critic_alone():
    agent = constant_agent(0.5, -2.0)
    before = [p.clone() for p in agent.critic.parameters()]
    objective("gcsl").update(agent, hand_batch(), Settings, loss_scale=1.0)
    assert all(torch.equal(a, b) for a, b in zip(before, agent.critic.parameters()))
    assert not torch.equal(agent.actor.net[-2].bias, torch.full((4,), math.atanh(0.5)))  # the actor moved


def random_batch(rng, n: int = 64, max_u: float = 1.0) -> dict:
    """n rows of FetchReach's shapes (obs 10, goal 3, action 4): normal inputs, uniform actions, rewards 0 / -1."""
    return {
        "o": rng.standard_normal((n, 10)).astype(np.float32),
        "o2": rng.standard_normal((n, 10)).astype(np.float32),
        "g": rng.standard_normal((n, 3)).astype(np.float32),
        "u": rng.uniform(-max_u, max_u, (n, 4)).astype(np.float32),
        "r": -(rng.random(n) < 0.5).astype(np.float32),
    }


def test_fast_td3bc_gradients_equal_its_autograd_specification():
    """The hand-written backprop with bc_alpha against kaoffline.rl.losses differentiated by autograd."""
    agent = DDPG(DDPGConfig(obs_dim=10), seed=1)
    batch = random_batch(np.random.default_rng(3))
    x, x2 = agent.batch_inputs(batch)
    u, r = torch.from_numpy(batch["u"]), torch.from_numpy(batch["r"])
    ref_c, ref_a = critic_loss(agent, x, x2, u, r), actor_loss(agent, x, u, bc_alpha=2.5)
    g_critic = torch.autograd.grad(ref_c, list(agent.critic.parameters()))
    g_actor = torch.autograd.grad(ref_a, list(agent.actor.parameters()))
    got = agent.losses_and_grads(x, x2, u, r, bc_alpha=2.5)  # ddpg_losses_and_grads at the agent's settings
    assert got[0] == pytest.approx(ref_c.item(), rel=1e-5) and got[1] == pytest.approx(ref_a.item(), rel=1e-5)
    for p, g in zip([*agent.critic.parameters(), *agent.actor.parameters()], [*g_critic, *g_actor]):
        torch.testing.assert_close(p.grad, g, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("actor_step", [True, False])
@pytest.mark.parametrize("max_u", [1.0, 2.0])
def test_fast_td3bc_twin_gradients_equal_its_autograd_specification(actor_step, max_u):
    """One `td3bc-twin` update on the hand-written backprop against kaoffline.rl.losses under
    autograd: both critics on the smaller target at the smoothed target action (the noise drawn from
    the objective's own stream), the actor (when it steps) through the first critic, every gradient
    times loss_scale 2. The second target starts apart from the first, so the minimum picks rows of
    both; 512 rows draw noise past the clip (0.5 max_u = 2.5 sigma) on some of them."""
    import copy

    from kaoffline.rl.losses import twin_critic_target

    agent = DDPG(DDPGConfig(obs_dim=10, max_u=max_u), seed=1)
    state = objective("td3bc-twin").new_state(Settings, agent)
    state.updates = 0 if actor_step else 1  # TD3's delay: the actor steps on every second update
    n = 512
    batch = random_batch(np.random.default_rng(4), n, max_u)
    noise = 0.2 * max_u * torch.from_numpy(copy.deepcopy(state.rng).standard_normal((n, 4), dtype=np.float32))
    assert (noise.abs() > 0.5 * max_u).any()
    x, x2 = agent.batch_inputs(batch)
    u, r = torch.from_numpy(batch["u"]), torch.from_numpy(batch["r"])
    cfg = agent.cfg
    with torch.no_grad():
        a2 = smoothed_target_action(agent.actor_target(x2), noise, 0.5, max_u)
        q1t, q2t = agent.critic_target(x2, a2), state.critic_target(x2, a2)
        y = twin_critic_target(r, q1t, q2t, cfg.gamma, cfg.clip_return)
    assert 0 < int((q1t < q2t).sum()) < n  # each target critic is the smaller on some rows
    ref_c = torch.mean(torch.square(y - agent.critic(x, u)))
    ref_c2 = torch.mean(torch.square(y - state.critic(x, u)))
    ref_a = actor_loss(agent, x, u, bc_alpha=2.5)
    g_critic = torch.autograd.grad(2 * ref_c, list(agent.critic.parameters()))
    g_critic2 = torch.autograd.grad(2 * ref_c2, list(state.critic.parameters()))
    g_actor = torch.autograd.grad(2 * ref_a, list(agent.actor.parameters()))
    actor_before = [p.detach().clone() for p in agent.actor.parameters()]

    got = objective("td3bc-twin").update(agent, batch, Settings, 2.0, state)
    assert got[0] == pytest.approx(ref_c.item(), rel=1e-5)
    pairs = [*zip(agent.critic.parameters(), g_critic), *zip(state.critic.parameters(), g_critic2)]
    if actor_step:
        assert got[1] == pytest.approx(ref_a.item(), rel=1e-5)
        pairs += list(zip(agent.actor.parameters(), g_actor))
    else:  # no actor gradient, no actor step; the loss reported is the last one (none yet)
        assert math.isnan(got[1]) and all(p.grad is None for p in agent.actor.parameters())
        assert all(torch.equal(a, b) for a, b in zip(actor_before, agent.actor.parameters()))
    for p, g in pairs:
        torch.testing.assert_close(p.grad, g, rtol=1e-4, atol=1e-6)


def reach_dataset(root, episodes=200):
    from kaoffline.collect import CollectConfig, collect

    collect(
        CollectConfig(env_id="FetchReach-v4", out=str(root), episodes=episodes, policy="random", seed=0), progress=False
    )
    return root


@pytest.fixture(scope="module")
def random_reach(tmp_path_factory):
    return reach_dataset(tmp_path_factory.mktemp("reach") / "random")


def offline_reach(dataset, out, **kw) -> PolicyTrainConfig:
    """An offline FetchReach run from `dataset` (HER future), with `kw` changed."""
    base = dict(env_id="FetchReach-v4", out=str(out), mode="offline", datasets=[str(dataset)], her="future")
    return PolicyTrainConfig(**{**base, **kw})


@pytest.mark.parametrize("name", ["td3bc", "gcsl"])
def test_offline_objectives_learn_fetch_reach_from_random_data(random_reach, tmp_path, name):
    """200 random-policy FetchReach episodes (asserted: under 20% of them succeed): 2 epochs of
    10 x 40 updates reach >= 70% of 20 deterministic test goals."""
    from kaoffline.data import read_frames

    frames = read_frames(random_reach)
    assert np.asarray(frames["next.success"]).reshape(-1, 50)[:, -1].mean() < 0.2
    cfg = offline_reach(random_reach, tmp_path / name, objective=name, epochs=2, cycles=10, test_episodes=20, seed=0)
    t = Trainer(cfg)
    try:
        t.load_datasets()
        rows = [t.run_epoch() for _ in range(cfg.epochs)]
    finally:
        t.close()
    assert rows[-1]["test_success_rate"] >= 0.7, rows


def test_the_action_penalty_setting_reaches_the_agent(random_reach, tmp_path):
    cfg = offline_reach(random_reach, tmp_path / "run", objective="td3bc", action_l2=0.0)
    t = Trainer(cfg)
    try:
        assert (t.agent.cfg.action_l2, PolicyTrainConfig.action_l2) == (0.0, 1.0)
    finally:
        t.close()


def resumed_twins(cfg, run) -> tuple[Trainer, Trainer]:
    """A run trained one epoch and saved, and a second trainer restored from its checkpoint, after
    one more epoch each: their rows of that epoch must be the same to the last bit (but the wall time)."""
    t, t2 = Trainer(cfg), Trainer(cfg)
    try:
        t.load_datasets()
        t.run_epoch()
        t.save()
        t2.restore(run / "checkpoints/last")
        assert t2.objective_state.updates == t.objective_state.updates == cfg.cycles * cfg.batches
        a, b = t.run_epoch(), t2.run_epoch()
    finally:
        t.close()
        t2.close()
    same = {k for k in a if k not in ("wall_time_s", "train_success_rate")}  # offline: no training episodes (NaN)
    assert {k: a[k] for k in same} == {k: b[k] for k in same}
    return t, t2


def test_a_resumed_wgcsl_run_continues_its_filter_bit_for_bit(random_reach, tmp_path):
    cfg = offline_reach(
        random_reach,
        tmp_path / "run",
        objective="wgcsl",
        wgcsl_filter=80.0,
        wgcsl_filter_step=5.0,
        epochs=2,
        cycles=2,
        batches=4,
        test_episodes=2,
        seed=0,
    )
    t, t2 = resumed_twins(cfg, tmp_path / "run")
    np.testing.assert_array_equal(t2.objective_state.queue, t.objective_state.queue)
    assert t.objective_state.updates == 16 and t.objective_state.stored == 16 * 256


def test_a_resumed_td3bc_twin_run_continues_its_twin_bit_for_bit(random_reach, tmp_path):
    """3 updates a cycle: the checkpoint falls between the actor's steps, and the noise stream,
    the second critic, its target and its Adam must all come back."""
    cfg = offline_reach(
        random_reach, tmp_path / "run", objective="td3bc-twin", epochs=2, cycles=1, batches=3, test_episodes=2, seed=0
    )
    t, t2 = resumed_twins(cfg, tmp_path / "run")
    for p, q in zip(t.objective_state.critic_target.parameters(), t2.objective_state.critic_target.parameters()):
        assert torch.equal(p, q)
    assert t.objective_state.updates == t2.objective_state.updates == 6


@pytest.mark.slow
@pytest.mark.parametrize("name", ["ddpg", "wgcsl", "td3bc-twin"])
def test_slower_offline_objectives_learn_fetch_reach_from_random_data(random_reach, tmp_path, name):
    test_offline_objectives_learn_fetch_reach_from_random_data(random_reach, tmp_path, name)


@pytest.mark.parametrize(
    "args, words",
    [
        (["--objective", "cql"], ["--objective cql", "ddpg, td3bc, td3bc-twin, gcsl, wgcsl"]),
        (["--objective", "td3bc"], ["--objective td3bc", "--mode offline"]),
        (
            ["--mode", "offline", "--objective", "gcsl", "--ca", "ca1", "--predictor", "p"],
            ["--objective gcsl", "--ca none"],
        ),
        (["--mode", "offline", "--objective", "wgcsl", "--precision", "bf16"], ["--precision bf16", "fp32"]),
        # a setting the chosen objective never reads is refused, not ignored
        (["--mode", "offline", "--objective", "td3bc", "--wgcsl-filter", "80"], ["--wgcsl-filter 80", "wgcsl"]),
        (["--mode", "offline", "--objective", "wgcsl", "--bc-alpha", "1"], ["--bc-alpha 1", "td3bc", "wgcsl"]),
        (["--mode", "offline", "--objective", "gcsl", "--action-l2", "0"], ["--action-l2 0", "ddpg or td3bc"]),
    ],
)
def test_bad_objective_requests_get_one_line_and_write_nothing(tmp_path, args, words):
    data = tmp_path / "data"
    data.mkdir()
    r = ka(
        "train", "policy", "--env", "FetchReach-v4", "--dataset", data, "--out", tmp_path / "run", *args, check=False
    )
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert all(w in r.stderr for w in words), r.stderr
    assert not (tmp_path / "run").exists()


def test_a_credit_strategy_on_data_without_a_success_is_refused(tmp_path):
    from conftest import tiny_dataset

    tiny_dataset(tmp_path / "never")  # a FetchPush episode of random values: goal and achieved goals ~0.5 m apart
    push_predictor = next(
        Path(__file__).resolve().parents[2].glob("results/paper/predictors/6e165d2fe22dd72a/predictor")
    )
    cfg = PolicyTrainConfig(
        env_id="FetchPush-v4",
        out=str(tmp_path / "run"),
        mode="offline",
        ca="ca1",
        her="future",
        predictor=str(push_predictor),
        datasets=[str(tmp_path / "never")],
    )
    with pytest.raises(TrainError, match="none of the 1 episodes .* reaches its goal"):
        t = Trainer(cfg)
        t.load_datasets()
    assert not (tmp_path / "run").exists()
