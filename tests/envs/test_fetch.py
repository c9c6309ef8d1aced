import numpy as np
import pytest

from kaoffline.envs import EnvError, FetchEnv, compute_reward, make_env


def _gym(env_id):
    import gymnasium as gym
    import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)
    return gym.make(env_id)


# The step path against gymnasium-robotics, to the bit: tests/envs/test_gymnasium_api.py


def test_compute_reward_equals_env_on_batches():
    env = _gym("FetchPush-v4").unwrapped
    rng = np.random.default_rng(1)
    a = rng.uniform(1.0, 1.5, (1000, 3))
    b = a + rng.normal(0, 0.05, (1000, 3))
    np.testing.assert_array_equal(compute_reward(a, b, 0.05), env.compute_reward(a, b, {}))
    assert set(np.unique(compute_reward(a, b))) == {-1.0, 0.0}


def _end_of_step_contact(env) -> bool:
    d = env.data
    return bool(env._touch_table[d.contact.geom1, d.contact.geom2].any())


def _lockstep(env_a, env_b, policy, episodes: int):
    """Both envs stepped with the same actions (the policy sees env_a); yields their step infos."""
    from kaoffline.collect import episode_seeds

    for i in range(episodes):
        seed, rng = episode_seeds(0, i)
        obs, _ = env_a.reset(seed=seed)
        env_b.reset(seed=seed)
        policy.reset()
        for _ in range(50):
            action = policy.act(obs, rng)
            (obs, *_, info_a), (obs_b, *_, info_b) = env_a.step(action), env_b.step(action)
            np.testing.assert_array_equal(obs["observation"], obs_b["observation"])
            yield info_a, info_b


@pytest.mark.parametrize("env_id, policy_name", [("FetchSlide-v4", "scripted"), ("FetchPush-v4", "random")])
def test_contact_truth_catches_hits_inside_one_step_and_gate_misses_none(env_id, policy_name):
    """The substep scan sees contacts an end-of-step check misses, and the distance gate never
    drops a contact the exhaustive scan finds."""
    from kaoffline.policies import make_policy

    gated, exact = make_env(env_id), make_env(env_id)
    exact.exact_contact = True
    policy = make_policy(policy_name, env_id, noise_std=0.3 if policy_name == "scripted" else 0.0)
    inside_only = total = 0
    for s1, s2 in _lockstep(gated, exact, policy, 12 if policy_name == "scripted" else 40):
        assert s1["contact"] == s2["contact"]
        total += s2["contact"]
        inside_only += s2["contact"] and not _end_of_step_contact(exact)
    assert total > 0
    if policy_name == "scripted":
        assert inside_only > 0


def test_untracked_contact_changes_nothing_but_the_flag():
    from kaoffline.policies import make_policy

    tracked, untracked = make_env("FetchPush-v4"), make_env("FetchPush-v4")
    untracked.track_contact = False
    contacts = 0
    for s1, s2 in _lockstep(tracked, untracked, make_policy("scripted", "FetchPush-v4", noise_std=0.3), 3):
        assert not s2["contact"]
        contacts += s1["contact"]
    assert contacts > 0


def test_bad_env_requests():
    # the whole message: the id asked for, what was expected, the ids there are
    known = "FetchReach-v4, FetchPush-v4, FetchPickAndPlace-v4, FetchSlide-v4"
    with pytest.raises(EnvError, match=f"^--env FetchFoo-v4: unknown env id, expected one of {known}$"):
        make_env("FetchFoo-v4")
    with pytest.raises(EnvError, match=r"^--zone far: FetchPush-v4 has no goal zones \(only FetchSlide-v4\)$"):
        make_env("FetchPush-v4", zone="far")
    with pytest.raises(EnvError, match="^--zone middle: expected one of all, near, far$"):
        make_env("FetchSlide-v4", zone="middle")
    with pytest.raises(EnvError, match="render_mode 'human'"):
        FetchEnv("FetchPush-v4", render_mode="human")
    with pytest.raises(EnvError, match="max_episode_steps 0"):
        FetchEnv("FetchPush-v4", max_episode_steps=0)
    with pytest.raises(EnvError, match=r"action of shape \(3,\)"):
        make_env("FetchPush-v4", seed=0).step(np.zeros(3, np.float32))
