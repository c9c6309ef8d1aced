import numpy as np
from fake_env import T, fake_episodes

from kaoffline.envs import compute_reward
from kaoffline.rl import contract_to_rows, relabel_probability, sample_her_transitions


def rows(n=64, seed=0):
    return contract_to_rows(fake_episodes(n, seed))


def test_future_goals_come_from_achieved_goals_after_t():
    ep = rows()
    b = sample_her_transitions(ep, 20000, np.random.default_rng(0), compute_reward, "future", 0.8)
    r = b["relabelled"]
    assert (b["goal_t"][r] >= b["t"][r] + 1).all() and (b["goal_t"][r] <= T).all()
    np.testing.assert_array_equal(b["g"][r], ep["ag"][b["ep"][r], b["goal_t"][r]])
    np.testing.assert_array_equal(b["g"][~r], ep["g"][b["ep"][~r], b["t"][~r]])
    # every future offset is drawn, the last achieved goal (index T) included
    assert set(np.unique(b["goal_t"][r] - b["t"][r])) == set(range(1, T + 1))


def test_rewards_are_recomputed_from_the_next_achieved_goal():
    ep = rows()
    b = sample_her_transitions(ep, 5000, np.random.default_rng(1), compute_reward, "future", 0.8)
    np.testing.assert_array_equal(b["ag2"], ep["ag"][b["ep"], b["t"] + 1])
    np.testing.assert_array_equal(b["r"], compute_reward(b["ag2"], b["g"]))
    # a goal taken from ag[t+1] is met by construction
    hit = b["relabelled"] & (b["goal_t"] == b["t"] + 1)
    assert hit.any() and (b["r"][hit] == 0).all()


def test_relabel_fraction_is_about_0_8():
    assert relabel_probability(4) == 0.8
    b = sample_her_transitions(
        rows(), 40000, np.random.default_rng(2), compute_reward, "future", relabel_probability(4)
    )
    assert abs(b["relabelled"].mean() - 0.8) < 0.01


def test_final_strategy_uses_the_last_achieved_goal():
    ep = rows()
    b = sample_her_transitions(ep, 3000, np.random.default_rng(3), compute_reward, "final", 0.8)
    r = b["relabelled"]
    np.testing.assert_array_equal(b["g"][r], ep["ag"][b["ep"][r], T])


def test_none_strategy_keeps_episode_goals():
    ep = rows()
    b = sample_her_transitions(ep, 1000, np.random.default_rng(4), compute_reward, "none")
    assert not b["relabelled"].any()
    np.testing.assert_array_equal(b["g"], ep["g"][b["ep"], b["t"]])
