import numpy as np

from fake_env import T, fake_episodes
from kaoffline.annotate import AnnotateConfig
from kaoffline.credit import assign_ca1_batch, converted_rewards, detect_key_actions
from kaoffline.envs import compute_reward
from kaoffline.rl import contract_to_rows, lookup_rewards, predicted_rewards, sample_her_transitions, variant_rewards
from kaoffline.rl.replay import UNKNOWN_KEY, EpisodeReplay

P = 5


def step_predictor(states, goals, actions):
    """A fake frozen predictor whose table jumps from 0 to 1 at input 3: every success at steps
    3..3+P-1 nominates input 3 (eq. 1)."""
    e, t_len = states.shape[:2]
    return np.broadcast_to((np.arange(t_len) >= 3).astype(np.float32)[None, :, None], (e, t_len, P)).copy()


def test_variant_rewards_credit_only_successful_episodes():
    ep = fake_episodes(40, seed=5)
    cfg = AnnotateConfig(strategy="ca1", distribution_length=3, min_nominations=1)
    r_orig, r_final = variant_rewards(ep, step_predictor, cfg)
    env_r = ep["next.reward"][..., 0]
    failed = ~(env_r == 0).any(axis=1)
    assert failed.any() and (~failed).any()
    np.testing.assert_array_equal(r_orig[failed], env_r[failed])         # failed: untouched
    changed = (r_orig != env_r).any(axis=1)
    assert changed[~failed].any() and not changed[failed].any()
    # under the final goal every episode succeeds at its last step at least
    final_r = compute_reward(ep["next.observation.achieved_goal"], ep["next.observation.achieved_goal"][:, -1:])
    assert (r_final != final_r).any()


def test_lookup_takes_the_variant_of_each_transition():
    ep = fake_episodes(30, seed=6)
    rows = contract_to_rows(ep)
    rows["r_orig"], rows["r_final"] = np.full((30, T), -7.0, np.float32), np.full((30, T), -9.0, np.float32)
    b = sample_her_transitions(rows, 500, np.random.default_rng(0), compute_reward, "final", 0.8)
    r = lookup_rewards(b, rows)
    assert (r[b["relabelled"]] == -9.0).all() and (r[~b["relabelled"]] == -7.0).all()


def test_predicted_rewards_touch_only_transitions_of_successful_episodes():
    ep = fake_episodes(50, seed=7)
    rows = contract_to_rows(ep)
    rows["r_orig"] = ep["next.reward"][..., 0]
    cfg = AnnotateConfig(strategy="ca1", distribution_length=3, min_nominations=1)
    b = sample_her_transitions(rows, 4000, np.random.default_rng(1), compute_reward, "future", 0.8)
    r = predicted_rewards(b, rows, step_predictor, cfg, compute_reward)
    # by hand: the whole episode under each transition's goal, key action, CA_1
    ep_r = compute_reward(rows["ag"][b["ep"], 1:], b["g"][:, None, :])
    r01 = converted_rewards(ep_r)
    goals = np.broadcast_to(b["g"][:, None, :], (len(b["g"]), T, 3))
    keys = detect_key_actions(step_predictor(rows["o"][b["ep"], :T], goals, rows["u"][b["ep"]]), r01, 1)
    keys = np.where(r01.any(axis=1), keys, -1)
    expect, _ = assign_ca1_batch(ep_r, keys, 3)
    rel = b["relabelled"]
    np.testing.assert_array_equal(r[rel], expect[np.arange(len(r)), b["t"]][rel])
    unsuccessful = rel & ~r01.any(axis=1)
    np.testing.assert_array_equal(r[unsuccessful], b["r"][unsuccessful])
    assert (r[rel] != b["r"][rel]).any()


def test_future_keys_are_worked_out_once_per_episode_and_goal_and_give_the_same_rewards():
    ep = fake_episodes(20, seed=8)
    replay = EpisodeReplay(obs_dim=ep["observation.state"].shape[-1], horizon=T, capacity=40 * T)
    rows = contract_to_rows(ep)
    rows["r_orig"] = ep["next.reward"][..., 0]
    replay.store(rows)
    seen = []

    def counting_predictor(states, goals, actions):
        seen.append(len(states))
        return step_predictor(states, goals, actions)

    cfg = AnnotateConfig(strategy="ca1", distribution_length=3, min_nominations=1)
    rng = np.random.default_rng(2)
    per_call = []
    for _ in range(3):
        b = sample_her_transitions(replay.episodes(), 1000, rng, compute_reward, "future", 0.8)
        before = sum(seen)
        cached = predicted_rewards(b, replay.episodes(), counting_predictor, cfg, compute_reward)
        per_call.append(sum(seen) - before)
        plain = predicted_rewards(b, rows, step_predictor, cfg, compute_reward)   # no future_keys: no cache
        np.testing.assert_array_equal(cached, plain)
        assert (cached != b["r"]).any()
    # 20 episodes x T goal indices: each pair went through the predictor at most once
    assert 0 < sum(per_call) <= 20 * T
    assert per_call[1] + per_call[2] < per_call[0]
    # storing a new episode in a row forgets what was worked out for the old one
    assert (replay.data["future_keys"][:20] != UNKNOWN_KEY).any()
    replay.store({k: v[:1] for k, v in rows.items()})
    assert (replay.data["future_keys"][replay.next - 1] == UNKNOWN_KEY).all()
