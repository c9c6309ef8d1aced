import numpy as np
from fake_env import T, fake_episodes

from kaoffline.annotate import AnnotateConfig
from kaoffline.credit import assign_ca1
from kaoffline.envs import compute_reward
from kaoffline.rl import contract_to_rows, lookup_rewards, predicted_rewards, sample_her_transitions, variant_rewards
from kaoffline.rl.buffer import UNKNOWN_KEY, EpisodeBuffer

P = 5


def step_predictor(states, goals, actions):
    """A fake frozen predictor whose table jumps from 0 to 1 at input 3: every success at steps
    3..3+P-1 nominates input 3 (eq. 1)."""
    e, t_len = states.shape[:2]
    return np.broadcast_to((np.arange(t_len) >= 3).astype(np.float32)[None, :, None], (e, t_len, P)).copy()


def step_key(successes):
    """The key action of `step_predictor`'s table, by hand from eq. 1 (P = 5): dP[t, j] = table[t, j]
    - table[t-1, j+1] is 1 at t = 3 (j <= 3) and 0 elsewhere, so a success i nominates 3 when input 3
    predicts it (3 <= i <= 3 + 3: dP_{3, i} = 1 needs j = i - 3 <= P - 2) and itself otherwise (all
    zeros, ties to the later t); the key is the most nominated, ties to the later; min_nominations 1."""
    votes = {}
    for i in successes:
        c = 3 if 3 <= i <= 6 else i
        votes[c] = votes.get(c, 0) + 1
    return max(votes, key=lambda t: (votes[t], t)) if votes else None


# Rows of fake_episodes(40, seed=5) worked by hand (CA_1, D = 3: R = 0, -1/3, -2/3 to k, k-1, k-2;
# a reward already 0 stays): (variant, episode, its success steps, key, rewards after credit)
VARIANT_HAND = [
    # successes 2..6: 2 nominates 2, 3..6 nominate 3 (4 votes): key 3; 3 and 2 are already 0, 1 gets -2/3
    ("orig", 0, [2, 3, 4, 5, 6], 3, [-1, -2 / 3, 0, 0, 0, 0, 0, -1, -1, -1]),
    # one success at 1: key 1 (1 vote); 1 stays 0, 0 gets -1/3 (the window stops at the start)
    ("orig", 1, [1], 1, [-1 / 3, 0, -1, -1, -1, -1, -1, -1, -1, -1]),
    # successes 5 (nominates 3) and 7 (nominates 7): one vote each, the later 7; 6 gets -1/3, 5 stays 0
    ("orig", 15, [5, 7], 7, [-1, -1, -1, -1, -1, 0, -1 / 3, 0, -1, -1]),
    # final goal = ag[T]: only the last step succeeds; key 9, 8 gets -1/3, 7 gets -2/3
    ("final", 3, [9], 9, [-1, -1, -1, -1, -1, -1, -1, -2 / 3, -1 / 3, 0]),
    # successes 0, 9 nominate themselves: key 9; 8 gets -1/3, 7 gets -2/3
    ("final", 0, [0, 9], 9, [0, -1, -1, -1, -1, -1, -1, -2 / 3, -1 / 3, 0]),
]


def test_variant_rewards_credit_only_successful_episodes():
    ep = fake_episodes(40, seed=5)
    cfg = AnnotateConfig(strategy="ca1", distribution_length=3, min_nominations=1)
    r_orig, r_final = variant_rewards(ep, step_predictor, cfg)
    assert r_orig.dtype == r_final.dtype == np.float32
    env_r = ep["next.reward"][..., 0]
    # the final goal's sparse rewards, from the definition: 0 where ||ag[t+1] - ag[T]|| <= 0.05
    ag2 = ep["next.observation.achieved_goal"].astype(np.float64)
    fin_r = -(np.linalg.norm(ag2 - ag2[:, -1:], axis=-1) > 0.05).astype(np.float32)
    assert (fin_r[:, -1] == 0).all()  # every episode succeeds under it
    failed = ~(env_r == 0).any(axis=1)
    assert failed.any() and (~failed).any()
    np.testing.assert_array_equal(r_orig[failed], env_r[failed])  # failed: untouched
    keys = {"orig": [], "final": []}
    for v, base, got in (("orig", env_r, r_orig), ("final", fin_r, r_final)):
        for n in range(len(base)):
            k = step_key(np.flatnonzero(base[n] == 0))
            keys[v].append(k)
            expected = base[n] if k is None else assign_ca1(base[n], k, 3)
            np.testing.assert_array_equal(got[n], expected, err_msg=f"{v} episode {n}")
    # both branches of the hand rule occur (key 3 from the table's step, a key nominating itself)
    for v in keys:
        found = [k for k in keys[v] if k is not None]
        assert 3 in found and any(k != 3 for k in found), v
    assert [k is None for k in keys["orig"]] == failed.tolist() and None not in keys["final"]
    for v, n, successes, k, hand in VARIANT_HAND:
        base, got = (env_r, r_orig) if v == "orig" else (fin_r, r_final)
        assert np.flatnonzero(base[n] == 0).tolist() == successes and step_key(successes) == k, (v, n)
        np.testing.assert_allclose(got[n], hand, rtol=0, atol=1e-7, err_msg=f"{v} episode {n}")


def test_lookup_takes_the_variant_of_each_transition():
    ep = fake_episodes(30, seed=6)
    rows = contract_to_rows(ep)
    rows["r_orig"], rows["r_final"] = np.full((30, T), -7.0, np.float32), np.full((30, T), -9.0, np.float32)
    b = sample_her_transitions(rows, 500, np.random.default_rng(0), compute_reward, "final", 0.8)
    r = lookup_rewards(b, rows)
    assert (r[b["relabelled"]] == -9.0).all() and (r[~b["relabelled"]] == -7.0).all()


# -- a hand-worked `future` minibatch ---------------------------------------------------------------
# Three episodes of T = 8 steps on a line (ag = (x, 0, 0)); the relabelled goals are achieved goals
# ag[goal_t]. HAND_AG[e][j] is x of ag[j], j = 0..8; the reward of step t is r_t = 0 if
# |ag[t+1] - goal| <= 0.05 else -1 (compute_reward).
HAND_T, HAND_P = 8, 6
HAND_AG = [
    [0, 0, 0, 0, 0.3, 0.6, 0.9, 0.9, 0.9],
    [0, 0.1, 0.2, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5],
    [0, 0.5, 0.5, 0, 0, 0.5, 0.5, 0.5, 0.5],
]
# The frozen predictor's table for (episode, goal x): a step at input k, table[t, j] = 1 if t >= k.
# eq. 1: dP[t, j] = table[t, j] - table[t-1, j+1] (t >= 1, j + 1 < p) = 1 iff t == k (j <= p - 2 = 4);
# the candidate of a success index i is the t in i-5..i with the largest dP[t, i-t], ties to the later
# t, so i nominates k when k <= i <= k + 4, and itself otherwise.
HAND_K = {(0, 0.9): 4, (0, 0.6): 4, (1, 0.5): 1, (2, 0.5): 3}
# By hand (CA_1, D = 3: R = 0, -1/3, -2/3 for k, k-1, k-2; a reward already 0 is never lowered):
#  ep 0, goal ag[8] = 0.9: r = [-1,-1,-1,-1,-1, 0, 0, 0]; successes 5,6,7 all nominate 4 (k <= i <= 8):
#        key 4 (3 votes) -> [-1, -1, -2/3, -1/3, 0, 0, 0, 0]
#  ep 0, goal ag[5] = 0.6: r = [-1,-1,-1,-1, 0,-1,-1,-1]; the one success (4) nominates 4 once,
#        below min_nominations = 2: no key action, the HER rewards stay
#  ep 1, goal ag[8] = 0.5: r = [-1,-1, 0, 0, 0, 0, 0, 0]; successes 2..5 nominate 1, 6 and 7 themselves:
#        key 1 (4 votes) -> actions 1, 0 (the window stops at the episode start): [-1/3, 0, 0, 0, 0, 0, 0, 0]
#  ep 2, goal ag[8] = 0.5: r = [ 0, 0,-1,-1, 0, 0, 0, 0]; success 0 nominates 0, 1 nominates 1,
#        4..7 nominate 3: key 3 (4 votes) -> actions 3, 2, 1 but r_1 = 0 stays: [0, 0, -1/3, 0, 0, 0, 0, 0]
# rows: (episode, t, relabelled, goal_t, goal x, HER reward r(ag[t+1], goal), expected reward)
HAND_ROWS = [
    (0, 2, True, 8, 0.9, -1.0, -2 / 3),  # the far end of the D = 3 window
    (0, 3, True, 8, 0.9, -1.0, -1 / 3),
    (0, 4, True, 8, 0.9, -1.0, 0.0),  # the key action
    (0, 1, True, 8, 0.9, -1.0, -1.0),  # before the window: the HER reward
    (0, 6, True, 8, 0.9, 0.0, 0.0),  # a success step
    (0, 3, True, 5, 0.6, -1.0, -1.0),  # succeeds, no key action (1 nomination): the HER reward
    (0, 4, True, 5, 0.6, 0.0, 0.0),
    (1, 0, True, 8, 0.5, -1.0, -1 / 3),  # window cut at the episode start
    (1, 1, True, 8, 0.5, -1.0, 0.0),  # the key action
    (2, 1, True, 8, 0.5, 0.0, 0.0),  # in the window, already r_s: never lowered to -2/3
    (2, 2, True, 8, 0.5, -1.0, -1 / 3),
    (2, 3, True, 8, 0.5, -1.0, 0.0),  # the key action
    (2, 0, True, 8, 0.5, 0.0, 0.0),
    # a relabelled goal under which the episode never succeeds (x = 2 is never achieved; the future
    # sampler never draws one, its goals are met at goal_t - 1): the HER reward stays, no predictor call
    (0, 2, True, 7, 2.0, -1.0, -1.0),
    # goals kept: the stored r_orig (values chosen unlike any HER or CA_1 reward)
    (1, 5, False, -1, None, -1.0, -0.4),
    (2, 2, False, -1, None, -1.0, -0.6),
]


def hand_episodes():
    e, t_len = len(HAND_AG), HAND_T
    ag = np.zeros((e, t_len + 1, 3), np.float32)
    ag[..., 0] = HAND_AG
    o = np.zeros((e, t_len + 1, 4), np.float32)
    o[..., :3] = ag
    o[..., 3] = np.arange(e)[:, None]  # the episode id, for the fake predictor
    u = np.zeros((e, t_len, 4), np.float32)
    u[..., 0] = np.arange(e)[:, None] + 0.1 * np.arange(t_len)[None, :]
    r_orig = np.full((e, t_len), -0.5, np.float32)
    r_orig[1, 5], r_orig[2, 2] = -0.4, -0.6
    return {"o": o, "ag": ag, "g": np.full((e, t_len, 3), 5.0, np.float32), "u": u, "r_orig": r_orig}


def hand_predictor(calls):
    def predict(states, goals, actions):
        assert states.shape[1:] == (HAND_T, 4) and goals.shape[1:] == (HAND_T, 3) and actions.shape[1:] == (HAND_T, 4)
        out = np.empty((len(states), HAND_T, HAND_P), np.float32)
        for n, (s, g, a) in enumerate(zip(states, goals, actions)):
            e = int(s[0, 3])
            assert (s[:, 3] == e).all() and (g == g[0]).all()
            np.testing.assert_array_equal(s[:, :3], np.asarray(HAND_AG, np.float32)[e, :HAND_T, None] * [1, 0, 0])
            np.testing.assert_array_equal(a[:, 0], e + 0.1 * np.arange(HAND_T, dtype=np.float32))
            k = HAND_K[(e, round(float(g[0, 0]), 3))]  # KeyError: a goal it should not see
            calls.append((e, round(float(g[0, 0]), 3)))
            out[n] = (np.arange(HAND_T) >= k).astype(np.float32)[:, None]
        return out

    return predict


def hand_batch(episodes):
    ep, t, rel, goal_t, gx, r_her, _ = (np.array(c) for c in zip(*HAND_ROWS))
    ep, t, goal_t = ep.astype(np.int64), t.astype(np.int64), goal_t.astype(np.int64)
    g = episodes["g"][ep, t].copy()
    g[rel] = 0.0
    g[rel, 0] = gx[rel].astype(np.float32)
    assert (goal_t[rel] >= t[rel] + 1).all()
    return {
        "o": episodes["o"][ep, t],
        "o2": episodes["o"][ep, t + 1],
        "ag": episodes["ag"][ep, t],
        "ag2": episodes["ag"][ep, t + 1],
        "g": g,
        "u": episodes["u"][ep, t],
        "r": r_her.astype(np.float32),
        "ep": ep,
        "t": t,
        "relabelled": rel.astype(bool),
        "goal_t": np.where(rel.astype(bool), goal_t, -1),
    }


def test_predicted_rewards_of_a_hand_worked_future_minibatch():
    episodes = hand_episodes()
    batch = hand_batch(episodes)
    # the HER rewards of the table are the sparse rewards of ag[t+1] under the row's goal
    np.testing.assert_array_equal(batch["r"], compute_reward(batch["ag2"], batch["g"]))
    expected = np.array([row[-1] for row in HAND_ROWS], np.float32)
    cfg = AnnotateConfig(strategy="ca1", distribution_length=3, min_nominations=2)
    calls = []
    r = predicted_rewards(batch, episodes, hand_predictor(calls), cfg, compute_reward)
    np.testing.assert_allclose(r, expected, rtol=0, atol=1e-6)
    assert sorted(set(calls)) == sorted(HAND_K)  # each (episode, goal) the table needs

    # the same through the replay's future_keys cache: the same rewards, the keys stored per
    # (episode, goal index) by hand (-1: no key), and no predictor call the second time
    episodes["future_keys"] = np.full((3, HAND_T + 1), UNKNOWN_KEY, np.int16)
    calls.clear()
    r = predicted_rewards(batch, episodes, hand_predictor(calls), cfg, compute_reward)
    np.testing.assert_allclose(r, expected, rtol=0, atol=1e-6)
    assert sorted(calls) == sorted(HAND_K)  # once per pair
    keys = np.full((3, HAND_T + 1), UNKNOWN_KEY)
    keys[0, 8], keys[0, 5], keys[1, 8], keys[2, 8] = 4, -1, 1, 3
    np.testing.assert_array_equal(episodes["future_keys"], keys)
    calls.clear()
    np.testing.assert_allclose(
        predicted_rewards(batch, episodes, hand_predictor(calls), cfg, compute_reward), expected, rtol=0, atol=1e-6
    )
    assert calls == []


def test_future_keys_are_worked_out_once_per_episode_and_goal_and_give_the_same_rewards():
    ep = fake_episodes(20, seed=8)
    replay = EpisodeBuffer(obs_dim=ep["observation.state"].shape[-1], horizon=T, capacity=40 * T)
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
        plain = predicted_rewards(b, rows, step_predictor, cfg, compute_reward)  # no future_keys: no cache
        np.testing.assert_array_equal(cached, plain)
        assert (cached != b["r"]).any()
    # 20 episodes x T goal indices: each pair went through the predictor at most once
    assert 0 < sum(per_call) <= 20 * T
    assert per_call[1] + per_call[2] < per_call[0]
    # storing a new episode in a row forgets what was worked out for the old one
    assert (replay.data["future_keys"][:20] != UNKNOWN_KEY).any()
    replay.store({k: v[:1] for k, v in rows.items()})
    assert (replay.data["future_keys"][replay.next - 1] == UNKNOWN_KEY).all()
