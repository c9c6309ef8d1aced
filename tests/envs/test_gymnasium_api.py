"""The Fetch envs as gymnasium envs: the registered ids, gymnasium's checker, the tuple API against
gymnasium-robotics' own envs, and SB3's HER replay buffer on a zoned env."""

import warnings

import gymnasium as gym
import numpy as np
import pytest

import kaoffline.envs  # noqa: F401  (registers the kaoffline/ ids)
from kaoffline.envs import EPISODE_LENGTH, GYMNASIUM_IDS, FetchEnv, make_env, reach_x

IDS = list(GYMNASIUM_IDS)


def _ref(env_id: str, **kw):
    """gymnasium-robotics' own env, as gymnasium.make builds it."""
    import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)
    return gym.make(env_id, **kw)


def _far(goal) -> bool:
    return bool(goal[0] > reach_x(goal[1]))


def test_the_six_ids_are_registered():
    assert IDS == [
        "kaoffline/FetchReach-v4",
        "kaoffline/FetchPush-v4",
        "kaoffline/FetchPickAndPlace-v4",
        "kaoffline/FetchSlide-v4",
        "kaoffline/FetchSlideNear-v4",
        "kaoffline/FetchSlideFar-v4",
    ]
    assert all(i in gym.registry for i in IDS)


@pytest.mark.parametrize("gym_id", IDS)
def test_gymnasium_check_env_passes(gym_id):
    env = gym.make(gym_id)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        from gymnasium.utils.env_checker import check_env

        check_env(env.unwrapped)
    # only the infinite bounds of the observation Box, which gymnasium-robotics' spaces share
    assert {str(w.message) for w in caught} <= {
        "\x1b[33mWARN: A Box observation space minimum value is -infinity. This is probably too low.\x1b[0m",
        "\x1b[33mWARN: A Box observation space maximum value is infinity. This is probably too high.\x1b[0m",
    }
    env.close()


@pytest.mark.parametrize("gym_id", ["kaoffline/FetchReach-v4", "kaoffline/FetchPush-v4"])
def test_spaces_equal_gymnasium_robotics(gym_id):
    env, ref = gym.make(gym_id), _ref(GYMNASIUM_IDS[gym_id][0])
    assert env.observation_space == ref.observation_space
    assert env.action_space == ref.action_space


def test_one_time_limit_on_either_path():
    """gymnasium.make: exactly one TimeLimit (gymnasium's), the env inside counts nothing;
    make_env: no wrapper, the env truncates itself at step 50."""
    wrapped = gym.make("kaoffline/FetchPush-v4")
    chain, e = [], wrapped
    while isinstance(e, gym.Wrapper):
        chain.append(type(e))
        e = e.env
    assert chain.count(gym.wrappers.TimeLimit) == 1 and wrapped.spec.max_episode_steps == EPISODE_LENGTH
    assert e.max_episode_steps is None

    longer = gym.make("kaoffline/FetchPush-v4", max_episode_steps=80)  # the one limit is gymnasium's to change
    plain = make_env("FetchPush-v4")
    assert type(plain) is FetchEnv
    for env, limit in ((wrapped, 50), (longer, 80), (plain, 50)):
        env.reset(seed=0)
        flags = [env.step(env.action_space.sample())[2:4] for _ in range(limit)]
        assert flags == [(False, False)] * (limit - 1) + [(False, True)]


def _reference_reset(ref, env_id: str, zone: str, seed: int):
    """gymnasium-robotics' reset; for a zone, goals redrawn from its generator until inside."""
    obs, info = ref.reset(seed=seed)
    sim, redrawn = ref.unwrapped, False
    while zone != "all" and _far(sim.goal) != (zone == "far"):
        sim.goal, redrawn = sim._sample_goal().copy(), True
    obs["desired_goal"] = sim.goal.copy()
    return obs, info, redrawn


@pytest.mark.parametrize("path", ["gymnasium.make", "make_env"])
@pytest.mark.parametrize(
    "gym_id",
    [
        "kaoffline/FetchReach-v4",
        "kaoffline/FetchPush-v4",
        "kaoffline/FetchPickAndPlace-v4",
        "kaoffline/FetchSlide-v4",
        "kaoffline/FetchSlideFar-v4",
    ],
)
def test_tuple_api_equals_gymnasium_robotics_to_the_bit(gym_id, path):
    env_id, zone = GYMNASIUM_IDS[gym_id]
    env = gym.make(gym_id) if path == "gymnasium.make" else make_env(env_id, zone=zone)
    ref = _ref(env_id)
    rng = np.random.default_rng(0)
    redraws = 0
    for episode in range(3):
        obs, info = env.reset(seed=episode)
        ref_obs, ref_info, redrawn = _reference_reset(ref, env_id, zone, episode)
        redraws += redrawn
        assert info == ref_info == {}
        for key in ref_obs:
            assert obs[key].dtype == ref_obs[key].dtype
            np.testing.assert_array_equal(obs[key], ref_obs[key], err_msg=key)
        for t in range(EPISODE_LENGTH):
            action = rng.uniform(-1, 1, 4).astype(np.float32)
            obs, reward, terminated, truncated, info = env.step(action)
            ref_obs, ref_reward, ref_terminated, ref_truncated, ref_info = ref.step(action)
            for key in ref_obs:
                np.testing.assert_array_equal(obs[key], ref_obs[key], err_msg=f"{key} step {t}")
            assert reward == ref_reward and (terminated, truncated) == (ref_terminated, ref_truncated)
            assert info["is_success"] == bool(ref_info["is_success"]) and type(info["is_success"]) is bool
            assert set(info) == {"is_success", "contact"} and type(info["contact"]) is bool
        assert truncated and not terminated
    if zone != "all":
        assert redraws > 0  # the zone changed some goal, so the comparison covered the redraw


def test_step_reward_is_compute_reward_of_the_step():
    """The GoalEnv identity HER relies on: reward == compute_reward(achieved, desired, info)."""
    env = gym.make("kaoffline/FetchPush-v4")
    env.reset(seed=3)
    for _ in range(EPISODE_LENGTH):
        obs, reward, _, _, info = env.step(env.action_space.sample())
        assert reward == env.unwrapped.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)


def test_compute_reward_on_batches_equals_gymnasium_robotics():
    env, ref = make_env("FetchSlide-v4"), _ref("FetchSlide-v4").unwrapped
    rng = np.random.default_rng(1)
    a = rng.uniform(1.0, 1.5, (500, 3))
    b = a + rng.normal(0, 0.05, (500, 3))
    infos = np.array([{} for _ in range(500)])  # as SB3's HER passes them
    ours, theirs = env.compute_reward(a, b, infos), ref.compute_reward(a, b, infos)
    assert ours.dtype == theirs.dtype == np.float32 and ours.shape == (500,)
    np.testing.assert_array_equal(ours, theirs)
    assert set(np.unique(ours)) == {-1.0, 0.0}


def test_rgb_frames_equal_gymnasium_robotics():
    env, ref = (
        gym.make("kaoffline/FetchPush-v4", render_mode="rgb_array"),
        _ref("FetchPush-v4", render_mode="rgb_array"),
    )
    try:
        env.reset(seed=4)
        ref.reset(seed=4)
        rng = np.random.default_rng(4)
        for _ in range(3):
            frame, ref_frame = env.render(), ref.render()
            assert frame.shape == (480, 480, 3) and frame.std() > 0
            np.testing.assert_array_equal(frame, ref_frame)
            action = rng.uniform(-1, 1, 4).astype(np.float32)
            env.step(action)
            ref.step(action)
    finally:
        env.close()
        ref.close()


def test_sb3_her_buffer_samples_far_goals_from_a_zoned_env():
    """SB3's own off-policy loop (random actions before learning_starts, so no gradient step)
    fills HerReplayBuffer from gymnasium.make("kaoffline/FetchSlideFar-v4"); the sampled
    transitions that keep their goal have far goals, the relabelled ones get gymnasium-robotics'
    reward for their new goal."""
    from stable_baselines3 import DDPG, HerReplayBuffer

    env = gym.make("kaoffline/FetchSlideFar-v4")
    model = DDPG(
        "MultiInputPolicy",
        env,
        replay_buffer_class=HerReplayBuffer,
        buffer_size=1000,
        learning_starts=10_000,
        replay_buffer_kwargs={"n_sampled_goal": 4, "goal_selection_strategy": "future"},
        seed=0,
        device="cpu",
    )
    model.learn(3 * EPISODE_LENGTH)
    buf = model.replay_buffer
    assert buf.pos == 3 * EPISODE_LENGTH and (buf.ep_length[: buf.pos, 0] == EPISODE_LENGTH).all()

    batch_size = 400
    s = buf.sample(batch_size)
    goal = s.observations["desired_goal"].numpy()
    next_achieved = s.next_observations["achieved_goal"].numpy()
    reward = s.rewards.numpy()[:, 0]
    n_real = batch_size - int(buf.her_ratio * batch_size)  # sample() puts the real transitions first
    real, virtual = slice(0, n_real), slice(n_real, None)
    assert 0 < n_real < batch_size
    assert all(_far(g) for g in goal[real])
    stored_goals = {tuple(g) for g in buf.observations["desired_goal"][: buf.pos, 0]}
    assert {tuple(g) for g in goal[real]} <= stored_goals
    # relabelled goals are achieved goals of the buffer, not the env's goals
    achieved = {tuple(g) for g in buf.next_observations["achieved_goal"][: buf.pos, 0]}
    assert {tuple(g) for g in goal[virtual]} <= achieved
    ref = _ref("FetchSlide-v4").unwrapped
    np.testing.assert_array_equal(reward, ref.compute_reward(next_achieved, goal, {}))
    assert (reward[virtual] == 0).any()  # the relabelling found successes the far goals never give
