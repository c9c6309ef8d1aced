"""The registry of credit-assignment strategies: its entries against the single-episode reference
functions, its one set of checks, and a strategy registered in a test reaching annotate, the
trainer's minibatch credit, the annotated-dataset check and the command line with no other edit."""

from pathlib import Path

import numpy as np
import pytest

from kaoffline.credit import (
    CREDITING_STRATEGIES,
    STRATEGY_NAMES,
    CreditConfig,
    CreditError,
    Strategy,
    assign,
    assign_ca1,
    assign_ca2,
    ca1_steps,
    ca2_steps,
    detect_key_action,
    register,
    strategy,
    unregister,
)
from kaoffline.envs import reach_x


def test_the_strategies_and_the_settings_each_reads():
    assert tuple(STRATEGY_NAMES) == ("none", "ca1", "ca2", "zone", "oracle-ca1", "oracle-ca2")
    assert tuple(CREDITING_STRATEGIES) == ("ca1", "ca2", "zone", "oracle-ca1", "oracle-ca2")
    # the oracles credit the decisive step found by replay: no key action is detected, no nominations
    assert [strategy(n).keys for n in STRATEGY_NAMES] == ["predicted"] * 4 + ["decisive"] * 2
    assert strategy("oracle-ca1").params == ("distribution_length",) and strategy("oracle-ca2").params == (
        "offset_length",
    )
    # section III-B: CA_1 spreads over D actions, CA_2 runs at most O; both need a key action
    assert strategy("none").params == ()
    assert set(strategy("ca1").params) == {"distribution_length", "min_nominations"}
    assert set(strategy("ca2").params) == {"offset_length", "min_nominations"}
    assert set(strategy("zone").params) == {"distribution_length", "offset_length", "min_nominations"}


@pytest.mark.parametrize("name", ["none", "ca1", "ca2", "zone"])
@pytest.mark.parametrize("offset", [None, 2])
def test_each_entry_equals_the_single_episode_reference(name, offset):
    rng = np.random.default_rng(7)
    e, t_len = 40, 12
    rewards = np.where(rng.random((e, t_len)) < 0.3, 0.0, -1.0).astype(np.float32)
    keys = rng.integers(-1, t_len, e)
    # goals on both sides of FetchSlide's reach (x = reach_x(y) is the boundary): near iff side < 0
    y = rng.uniform(0.5, 1.0, e)
    side = rng.choice([-0.05, 0.05], e)
    near = side < 0
    assert near.any() and (~near).any() and (keys >= 0).any() and (keys < 0).any()
    x = reach_x(y) + side
    goals = np.broadcast_to(np.stack([x, y, np.full(e, 0.42)], -1)[:, None, :], (e, t_len, 3))
    out, credited = assign(
        rewards, keys, goals, CreditConfig(strategy=name, distribution_length=3, offset_length=offset)
    )
    assert out.dtype == np.float32 and credited.dtype == bool
    for n in range(e):
        k = int(keys[n])
        use = "none" if name == "none" or k < 0 else name
        if use == "zone":
            use = "ca1" if near[n] else "ca2"
        if use == "none":
            expected, steps = rewards[n], []
        elif use == "ca1":
            expected, steps = assign_ca1(rewards[n], k, 3), ca1_steps(k, 3).tolist()
        else:
            expected, steps = assign_ca2(rewards[n], k, offset), ca2_steps(rewards[n], k, offset).tolist()
        np.testing.assert_array_equal(out[n], expected, err_msg=f"{name} episode {n}")
        assert np.flatnonzero(credited[n]).tolist() == steps, f"{name} episode {n}"


# Four episodes of T = 6, r = [-1, -1, -1, -1, -1, 0] (first success f = 5), D = 3, at FetchSlide's
# reach boundary reach_x(0.75) = 1.4263 (a measured knot: np.interp returns it exactly). By hand:
#  0: near (x = 1.2), key 3 -> CA_1: actions 3, 2, 1 get 0, -1/3, -2/3
#  1: far (x = 1.4264), key 3 -> CA_2: actions 3 .. f-1 = 3, 4 get 0; O = 1: action 3 only
#  2: far, no key -> unchanged, nothing credited
#  3: near (x = 1.4263: on the boundary, x <= reach_x(y) is near), key 1 -> CA_1: actions 1, 0 get 0, -1/3
ZONE_X = [1.2, 1.4264, 1.6, 1.4263]
ZONE_KEYS = [3, 3, -1, 1]
ZONE_HAND = {  # offset_length: (rewards, credited) of the four episodes
    None: (
        [[-1, -2 / 3, -1 / 3, 0, -1, 0], [-1, -1, -1, 0, 0, 0], [-1, -1, -1, -1, -1, 0], [-1 / 3, 0, -1, -1, -1, 0]],
        [[0, 1, 1, 1, 0, 0], [0, 0, 0, 1, 1, 0], [0, 0, 0, 0, 0, 0], [1, 1, 0, 0, 0, 0]],
    ),
    1: (
        [[-1, -2 / 3, -1 / 3, 0, -1, 0], [-1, -1, -1, 0, -1, 0], [-1, -1, -1, -1, -1, 0], [-1 / 3, 0, -1, -1, -1, 0]],
        [[0, 1, 1, 1, 0, 0], [0, 0, 0, 1, 0, 0], [0, 0, 0, 0, 0, 0], [1, 1, 0, 0, 0, 0]],
    ),
}


@pytest.mark.parametrize("offset", [None, 1])
def test_zone_by_hand_near_rows_are_ca1_far_rows_ca2(offset):
    assert reach_x(0.75) == 1.4263
    rewards = np.tile(np.array([-1, -1, -1, -1, -1, 0], np.float32), (4, 1))
    goals = np.zeros((4, 6, 3))
    goals[..., 0] = np.array(ZONE_X)[:, None]
    goals[..., 1], goals[..., 2] = 0.75, 0.42
    out, credited = assign(
        rewards, np.array(ZONE_KEYS), goals, CreditConfig(strategy="zone", distribution_length=3, offset_length=offset)
    )
    hand_rewards, hand_credited = ZONE_HAND[offset]
    np.testing.assert_allclose(out, hand_rewards, rtol=0, atol=1e-7)
    assert credited.astype(int).tolist() == hand_credited


@pytest.mark.parametrize(
    "kw, words",
    [
        ({"distribution_length": 0}, ["--distribution-length 0", "positive whole number"]),
        ({"offset_length": 0}, ["--offset-length 0", "auto or a positive whole number"]),
        ({"offset_length": "x"}, ["--offset-length x", "auto or"]),
        ({"min_nominations": -1}, ["--min-nominations -1", "positive whole number"]),
        ({"strategy": "none"}, ["--strategy none", "expected one of ca1, ca2, zone"]),
        ({"strategy": "ca3"}, ["--strategy ca3", "expected one of ca1, ca2, zone"]),
    ],
)
def test_bad_settings_are_one_line_errors(kw, words):
    with pytest.raises(CreditError) as e:
        CreditConfig(**kw).validate()
    assert "\n" not in str(e.value)
    for w in words:
        assert w in str(e.value)


def test_the_policy_config_takes_the_same_defaults_and_checks():
    from kaoffline.rl.config import PolicyTrainConfig, TrainError

    c, p = CreditConfig(), PolicyTrainConfig(env_id="FetchPush-v4", out="x")
    assert (
        (p.distribution_length, p.offset_length, p.min_nominations)
        == (c.distribution_length, c.offset_length, c.min_nominations)
        == (5, None, 2)
    )
    with pytest.raises(TrainError, match="^--offset-length 0: expected auto or a positive whole number$"):
        PolicyTrainConfig(env_id="FetchPush-v4", out="x", offset_length=0).validate()


def test_register_refuses_a_taken_name_and_unknown_settings():
    with pytest.raises(ValueError, match="already registered"):
        register(Strategy("ca1", lambda *a: a, (), "again"))
    with pytest.raises(ValueError, match="horizon"):
        register(Strategy("toy", lambda *a: a, ("horizon",), "reads a setting that is not one"))
    assert "toy" not in STRATEGY_NAMES


# -- a strategy added in a test --------------------------------------------------------------------
def credit_key_only(rewards, keys, goals, cfg):
    """r_s at the key action only."""
    credited = (keys[:, None] >= 0) & (keys[:, None] == np.arange(rewards.shape[1])[None, :])
    return np.where(credited, np.float32(cfg.r_s), rewards).astype(np.float32), credited


@pytest.fixture
def toy():
    calls = []

    def counted(rewards, keys, goals, cfg):
        calls.append(len(rewards))
        return credit_key_only(rewards, keys, goals, cfg)

    register(Strategy("toy", counted, ("min_nominations",), "r_s at the key action only"))
    try:
        yield calls
    finally:
        unregister("toy")
    assert "toy" not in STRATEGY_NAMES


def test_a_registered_strategy_annotates(toy):
    from kaoffline.annotate import annotate_episodes

    rng = np.random.default_rng(0)
    e, t_len, p = 6, 50, 50
    ep = {
        "observation.state": rng.random((e, t_len, 25)),
        "action": rng.random((e, t_len, 4)),
        "observation.desired_goal": np.tile([1.2, 0.7, 0.42], (e, t_len, 1)),
        "next.observation.achieved_goal": np.tile([1.0, 0.7, 0.42], (e, t_len, 1)),
    }
    rewards = -np.ones((e, t_len, 1), np.float32)
    rewards[:3, 30:] = 0.0
    ep["next.reward"] = rewards
    tables = rng.random((e, t_len, p))
    cols, summary = annotate_episodes(ep, lambda s, g, a: tables, CreditConfig(strategy="toy", min_nominations=1))
    assert toy  # the registered function ran
    for n in range(e):
        r = rewards[n, :, 0].copy()
        k = detect_key_action(tables[n], (r == 0).astype(np.float32), 1) if n < 3 else None
        assert (k is not None) == (n < 3)  # min_nominations = 1: every successful episode has a key
        if k is not None:
            r[k] = 0.0
        np.testing.assert_array_equal(cols["annotation.orig.reward"][n, :, 0], r)
    assert summary["orig"]["successful_episodes"] == 3 and summary["orig"]["key_actions"] == 3


# One episode of T = 6 on a line; goal x = 0.6 = ag[3]: r = [-1, -1, 0, 0, 0, 0]. The predictor's
# table steps from 0 to 1 at input 1, so dP[t, j] = 1 iff t = 1 (j <= p - 2 = 2): successes 2 and 3
# nominate 1; 4 and 5 see only zeros and nominate themselves (ties go to the later t). Key 1 (2 votes).
TOY_AG = [0, 0, 0.3, 0.6, 0.6, 0.6, 0.6]
TOY_T, TOY_P = 6, 4


def toy_tables(states, goals, actions):
    return np.broadcast_to(
        (np.arange(TOY_T) >= 1).astype(np.float32)[None, :, None], (len(states), TOY_T, TOY_P)
    ).copy()


def test_a_registered_strategy_credits_the_trainers_minibatch(toy):
    from kaoffline.envs import compute_reward
    from kaoffline.rl import predicted_rewards

    ag = np.zeros((1, TOY_T + 1, 3), np.float32)
    ag[0, :, 0] = TOY_AG
    episodes = {
        "o": np.zeros((1, TOY_T + 1, 4), np.float32),
        "ag": ag,
        "u": np.zeros((1, TOY_T, 4), np.float32),
        "g": np.full((1, TOY_T, 3), 5.0, np.float32),
        "r_orig": np.full((1, TOY_T), -0.5, np.float32),
    }
    assert (
        detect_key_action(toy_tables(episodes["o"][:, :TOY_T], None, None)[0], np.array([0, 0, 1, 1, 1, 1], np.float32))
        == 1
    )
    t = np.array([0, 1, 2, 4])
    relabelled = np.array([True, True, True, False])
    g = np.zeros((4, 3), np.float32)
    g[:, 0] = 0.6
    batch = {
        "r": compute_reward(ag[0, t + 1], g).astype(np.float32),
        "relabelled": relabelled,
        "ep": np.zeros(4, np.int64),
        "t": t,
        "g": g,
        "goal_t": np.where(relabelled, 3, -1),
    }
    np.testing.assert_array_equal(batch["r"], [-1, -1, 0, 0])
    r = predicted_rewards(batch, episodes, toy_tables, CreditConfig(strategy="toy"), compute_reward)
    # key 1 gets r_s; step 0 keeps its HER reward (CA_1 with D = 5 would give it -1/5); step 2 is
    # a success; the last row kept its goal: the stored r_orig
    np.testing.assert_array_equal(r, np.array([-1.0, 0.0, 0.0, -0.5], np.float32))


def test_a_registered_strategy_reaches_the_trainer(toy, tmp_path):
    from kaoffline.predictor.model import PredictorConfig, RewardPredictor, save_predictor
    from kaoffline.rl import PolicyTrainConfig, Trainer

    save_predictor(RewardPredictor(PredictorConfig(obs_dim=10, horizon=5, env_id="FetchReach-v4")), tmp_path / "pred")
    cfg = PolicyTrainConfig(
        env_id="FetchReach-v4",
        out=str(tmp_path / "run"),
        ca="toy",
        her="future",
        predictor=str(tmp_path / "pred"),
        episodes_per_worker=1,
        test_episodes=1,
        cycles=1,
        batches=1,
        batch_size=32,
        seed=1,
    )
    t = Trainer(cfg)
    try:
        eps = t.collect_episodes(1, explore=True, first_index=0, stream=0)
        t.store({k: np.stack([e[k] for e in eps]) for k in eps[0]})
        stored = len(toy)
        assert stored == 2  # the two goal variants of the stored episode
        t.sample()
        assert len(toy) == stored + 1  # the relabelled goals of the minibatch
    finally:
        t.close()


def test_the_annotated_dataset_check_compares_what_the_strategy_reads(toy, tmp_path):
    from kaoffline.data.schema import DataError
    from kaoffline.rl.datasets import check_annotation

    frames = {"annotation.orig.reward": None, "annotation.final.reward": None}
    made = {"annotation": {"strategy": "toy", "distribution_length": 9, "offset_length": 9, "min_nominations": 2}}
    run = {"strategy": "toy", "distribution_length": 5, "offset_length": None, "min_nominations": 2}
    check_annotation(Path(tmp_path), frames, made, run)  # D and O differ: the toy reads neither
    with pytest.raises(DataError, match="annotation.min_nominations is 2, but this run has --min-nominations 3"):
        check_annotation(Path(tmp_path), frames, made, {**run, "min_nominations": 3})
    # CA_1 reads D: the same dataset settings refused
    with pytest.raises(DataError, match="annotation.distribution_length is 9"):
        check_annotation(
            Path(tmp_path),
            frames,
            {"annotation": {**made["annotation"], "strategy": "ca1"}},
            {**run, "strategy": "ca1"},
        )


def test_a_registered_strategy_is_a_choice_of_the_command_line(toy):
    from kaoffline.cli.main import build_parser
    from kaoffline.credit import CreditConfig
    from kaoffline.rl.config import PolicyTrainConfig
    from kaoffline.settings import config_from_args

    parser = build_parser()
    args = parser.parse_args(
        ["train", "policy", "--env", "FetchPush-v4", "--out", "x", "--ca", "toy", "--predictor", "p"]
    )
    cfg = config_from_args(PolicyTrainConfig, args)
    assert cfg.ca == "toy"
    cfg.validate()
    args = build_parser().parse_args(
        ["annotate", "--dataset", "d", "--predictor", "p", "--strategy", "toy", "--out", "o"]
    )
    acfg = config_from_args(CreditConfig, args)
    acfg.validate()
    assert acfg.strategy == "toy"
    for argv in (["train", "policy"], ["annotate"]):
        sub = build_parser()
        for name in argv:
            sub = next(a for a in sub._actions if a.dest in ("command", "what")).choices[name]
        assert "toy" in sub.format_help()


def test_an_unregistered_strategy_is_refused_again():
    from kaoffline.rl.config import PolicyTrainConfig, TrainError

    with pytest.raises(TrainError, match="^--ca toy: expected one of none, ca1, ca2, zone, oracle-ca1, oracle-ca2$"):
        PolicyTrainConfig(env_id="FetchPush-v4", out="x", ca="toy", predictor="p").validate()
