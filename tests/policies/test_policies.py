import numpy as np
import pytest

from kaoffline.collect import CollectConfig, CollectError, episode_seeds, rollout
from kaoffline.envs import make_env
from kaoffline.policies import ExplorationWrapper, RandomPolicy, make_policy
from kaoffline.policies.base import PolicyError


def test_random_and_exploration_stay_in_the_action_box():
    rng = np.random.default_rng(0)
    obs, _ = make_env("FetchPush-v4").reset(seed=0)
    acts = np.array([RandomPolicy().act(obs, rng) for _ in range(500)])
    assert acts.dtype == np.float32 and acts.min() >= -1 and acts.max() <= 1 and acts.std() > 0.5
    noisy = ExplorationWrapper(make_policy("scripted", "FetchPush-v4"), noise_std=5.0)
    assert np.abs(noisy.act(obs, rng)).max() <= 1.0


def test_scripted_push_expert_succeeds_on_most_episodes():
    env, policy = make_env("FetchPush-v4"), make_policy("scripted", "FetchPush-v4")
    wins = [rollout(env, policy, *episode_seeds(0, i))["next.success"][-1, 0] for i in range(10)]
    assert np.mean(wins) >= 0.7


def test_slide_striker_hits_once():
    env, policy = make_env("FetchSlide-v4"), make_policy("scripted-strike", "FetchSlide-v4")
    contacts = [rollout(env, policy, *episode_seeds(0, i))["complementary_info.contact"].sum() for i in range(8)]
    assert 0 < np.median(contacts) <= 3


def test_random_striker_hits_once_with_a_strength_drawn_at_the_hit():
    """Contact only in the hit's step and the next; the hit's size differs from episode to episode
    while the steps before it do not tell it."""
    env, policy = make_env("FetchSlide-v4"), make_policy("scripted-random-strike", "FetchSlide-v4", noise_std=0.1)
    spans, hits = [], []
    for i in range(8):
        ep = rollout(env, policy, *episode_seeds(0, i))
        steps = np.flatnonzero(ep["complementary_info.contact"][:, 0])
        if len(steps):
            spans.append(steps[-1] - steps[0])
            hits.append(np.linalg.norm(ep["action"][steps[0], :2]))
    assert len(spans) >= 6 and np.median(spans) <= 1
    assert np.std(hits) > 0.05


def test_unknown_scripted_variants_are_refused():
    # the variant, the env asked for, and which envs each variant exists for
    where = (
        "scripted exists for FetchPush-v4 and FetchSlide-v4, "
        "scripted-strike and scripted-random-strike for FetchSlide-v4"
    )
    with pytest.raises(PolicyError, match=f"^no scripted-strike expert for FetchPush-v4: {where}$"):
        make_policy("scripted-strike", "FetchPush-v4")
    with pytest.raises(PolicyError, match=f"^no scripted expert for FetchReach-v4: {where}$"):
        make_policy("scripted", "FetchReach-v4")
    refused = f"^--policy scripted-strike: no scripted-strike expert for FetchPush-v4: {where}$"
    with pytest.raises(CollectError, match=refused):
        CollectConfig(env_id="FetchPush-v4", out="x", episodes=1, policy="scripted-strike").validate()
