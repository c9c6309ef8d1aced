"""The paper's worked example (Figs. 4-8) and the edge cases of section III-B."""

import numpy as np
import pytest

from kaoffline.credit import (
    assign_ca1,
    assign_ca1_batch,
    assign_ca2,
    assign_ca2_batch,
    assign_zone,
    ca1_steps,
    ca2_steps,
    converted_rewards,
    detect_key_action,
    detect_key_actions,
    differential_table,
    differential_tables,
    key_action_candidates,
    key_action_candidates_batch,
    reward_labels,
)

REWARDS = np.array([-1, -1, -1, -1, 0, 0, 0], dtype=np.float32)  # Fig. 3: success from t = 4


def paper_table() -> np.ndarray:
    """A 7 x 5 predicted-reward table holding the values of Fig. 5 that the text quotes."""
    p = {
        (0, 4): 0.68,
        (1, 4): 0.75,
        (2, 4): 0.95,
        (3, 4): 0.89,
        (4, 4): 0.96,
        (1, 1): -0.36,
        (1, 2): 0.15,
        (1, 3): 0.53,
        (1, 5): 0.81,
        (2, 5): 0.98,
        (3, 5): 0.92,
        (4, 5): 0.97,
        (5, 5): 0.99,
        (2, 6): 0.90,
        (3, 6): 0.85,
        (4, 6): 0.97,
        (5, 6): 0.98,
        (6, 6): 0.99,
    }
    table = np.full((7, 5), 0.1)
    for (t, i), v in p.items():
        table[t, i - t] = v
    return table


def test_worked_example_labels():
    r01 = converted_rewards(REWARDS)
    assert r01.tolist() == [0, 0, 0, 0, 1, 1, 1]
    labels = reward_labels(r01, 5)
    assert labels[1].tolist() == [0, 0, 0, 1, 1]
    assert labels[6].tolist() == [1, 1, 1, 1, 1]  # past the end: the last reward repeated
    assert labels.shape == (7, 5)


def test_worked_example_differential_and_key_action():
    table, r01 = paper_table(), converted_rewards(REWARDS)
    d = differential_table(table)
    # dP_{t, r4} for t = 0..4 (Fig. 6): 0, 0.07, 0.20, -0.06, 0.07
    np.testing.assert_allclose([d[t, 4 - t] for t in range(5)], [0, 0.07, 0.20, -0.06, 0.07], atol=1e-12)
    assert d[2, 4] == 0.0  # dP_{2, r6} = 0: P_{1, r6} does not exist with p = 5
    assert key_action_candidates(table, r01) == {4: 2, 5: 2, 6: 4}  # nominations a2, a2, a4
    assert detect_key_action(table, r01) == 2


def test_worked_example_credit_assignment():
    np.testing.assert_allclose(assign_ca1(REWARDS, 2, 3), [-2 / 3, -1 / 3, 0, -1, 0, 0, 0], rtol=1e-6)  # Fig. 7b
    assert assign_ca2(REWARDS, 2).tolist() == [-1, -1, 0, 0, 0, 0, 0]  # Fig. 8b
    assert ca1_steps(2, 3).tolist() == [0, 1, 2]
    assert ca2_steps(REWARDS, 2).tolist() == [2, 3]


def test_candidate_ties_go_to_the_later_timestep():
    table = np.zeros((4, 4))  # every differential is 0: all inputs tie
    r01 = np.array([0, 0, 1, 1], dtype=np.float32)
    assert key_action_candidates(table, r01) == {2: 2, 3: 3}


def test_key_action_ties_go_to_the_later_timestep():
    table = np.zeros((6, 6))
    table[1, 3:] = 1.0  # input 1 jumps for rewards 4, 5 (j = 3, 4 -> i = 4, 5)
    table[3, 1:] = 2.0  # input 3 jumps more for i = 4..8 ... but only inside its own window
    r01 = np.array([0, 0, 0, 0, 1, 1], dtype=np.float32)
    cands = key_action_candidates(table, r01)
    assert cands == {4: 3, 5: 3}
    table2 = np.zeros((6, 6))
    table2[1, 3] = 1.0  # i = 4 nominates t = 1
    table2[3, 2] = 1.0  # i = 5 nominates t = 3
    # by hand (eq. 1, dP[t, j] = table2[t, j] - table2[t-1, j+1]):
    #  i = 4: dP_{t, r4} for t = 0..4 = 0, table2[1,3] - table2[0,4] = 1, table2[2,2] - table2[1,3] = -1, 0, 0 -> t = 1
    #  i = 5: dP_{t, r5} for t = 0..5 = 0, 0, 0, table2[3,2] - table2[2,3] = 1, table2[4,1] - table2[3,2] = -1, 0 -> t = 3
    assert key_action_candidates(table2, r01) == {4: 1, 5: 3}
    assert detect_key_action(table2, r01, min_nominations=1) == 3  # one nomination each: later wins


def test_too_few_nominations_means_no_credit_assignment():
    table2 = np.zeros((6, 6))
    table2[1, 3] = 1.0
    table2[3, 2] = 1.0
    r01 = np.array([0, 0, 0, 0, 1, 1], dtype=np.float32)
    assert detect_key_action(table2, r01, min_nominations=2) is None
    assert detect_key_action(np.zeros((5, 5)), np.zeros(5)) is None  # no success at all


def test_ca1_near_the_episode_start_and_never_lowers_a_success():
    r = np.array([-1, -1, 0, -1, 0], dtype=np.float32)
    np.testing.assert_allclose(assign_ca1(r, 1, 5), [-0.2, 0.0, 0, -1, 0])  # stops at t = 0
    np.testing.assert_allclose(assign_ca1(r, 3, 3), [-1, -2 / 3, 0, 0, 0], rtol=1e-6)  # t = 2 stays 0


def test_ca2_when_the_key_action_is_itself_a_success_step():
    r = np.array([-1, 0, 0, -1, 0], dtype=np.float32)
    assert assign_ca2(r, 1).tolist() == r.tolist()
    assert ca2_steps(r, 1).tolist() == [1]
    assert assign_ca2(r, 3).tolist() == [-1, 0, 0, 0, 0]
    assert ca2_steps(r, 3).tolist() == [3]  # k = 3, f = 4: the actions 3 .. 3
    # the batched form marks the key action alone as credited and changes nothing at k = 1
    out, credited = assign_ca2_batch(r[None].repeat(2, 0), np.array([1, 3]))
    assert out.tolist() == [[-1, 0, 0, -1, 0], [-1, 0, 0, 0, 0]]
    assert credited.tolist() == [[False, True, False, False, False], [False, False, False, True, False]]


def test_ca2_offset_length_caps_the_credited_actions():
    # by hand (DESIGN, CA_2): k = 1, f = 5 (the first success after k); the actions k .. f-1 = 1..4,
    # at most O of them: O = 2 -> 1, 2; O = f - k = 4 (the paper's auto) or more -> 1..4
    r = np.array([-1, -1, -1, -1, -1, 0], dtype=np.float32)
    assert assign_ca2(r, 1, offset_length=2).tolist() == [-1, 0, 0, -1, -1, 0]
    assert assign_ca2(r, 1).tolist() == [-1, 0, 0, 0, 0, 0]
    assert ca2_steps(r, 1, offset_length=2).tolist() == [1, 2]
    assert ca2_steps(r, 1, offset_length=1).tolist() == [1]
    assert (
        ca2_steps(r, 1).tolist()
        == ca2_steps(r, 1, offset_length=4).tolist()
        == ca2_steps(r, 1, offset_length=9).tolist()
        == [1, 2, 3, 4]
    )
    rows = r[None].repeat(5, 0)
    keys = np.array([1, 1, 1, 1, 1])
    hand = {
        2: ([-1, 0, 0, -1, -1, 0], [0, 1, 1, 0, 0, 0]),
        1: ([-1, 0, -1, -1, -1, 0], [0, 1, 0, 0, 0, 0]),
        4: ([-1, 0, 0, 0, 0, 0], [0, 1, 1, 1, 1, 0]),
        9: ([-1, 0, 0, 0, 0, 0], [0, 1, 1, 1, 1, 0]),
        None: ([-1, 0, 0, 0, 0, 0], [0, 1, 1, 1, 1, 0]),
    }
    for o, (rewards, mask) in hand.items():
        out, credited = assign_ca2_batch(rows, keys, offset_length=o)
        assert out.dtype == np.float32 and credited.dtype == bool
        assert out.tolist() == [rewards] * 5, o
        assert credited.astype(int).tolist() == [mask] * 5, o


def test_horizon_shorter_than_the_episode():
    # dyadic values: every differential is exact, so the candidate is unique
    table = np.full((10, 3), 0.25)
    table[7, 1] = 0.75  # P_{7, r8}
    table[8, 0] = 0.5  # P_{8, r8}
    table[5, 1] = 1.0  # P_{5, r6}: the largest jump of the table, but input 5 cannot predict reward 8 (p = 3)
    d = differential_table(table)
    assert (d[0] == 0).all() and (d[:, -1] == 0).all()
    assert d[5, 1] == table[5, 1] - table[4, 2] == 0.75
    r01 = np.zeros(10)
    r01[8] = 1
    # only inputs 6, 7, 8 predict reward 8: dP_{6, r8} = 0 (P_{5, r8} does not exist),
    # dP_{7, r8} = 0.75 - P_{6, r8} = 0.5, dP_{8, r8} = 0.5 - P_{7, r8} = -0.25 -> input 7
    assert [d[t, 8 - t] for t in (6, 7, 8)] == [0.0, 0.5, -0.25]
    assert key_action_candidates(table, r01) == {8: 7}
    assert detect_key_action(table, r01, min_nominations=1) == 7
    assert detect_key_action(table, r01) is None  # one nomination, below the paper's 2


def test_zone_strategy_uses_ca1_near_and_ca2_far():
    r = np.array([-1, -1, -1, -1, 0, 0], dtype=np.float32)
    near, far = np.array([1.2, 0.75, 0.41]), np.array([1.6, 0.75, 0.41])
    assert assign_zone(r, 2, near, 3).tolist() == assign_ca1(r, 2, 3).tolist()
    assert assign_zone(r, 2, far, 3).tolist() == assign_ca2(r, 2).tolist()
    # by hand: near (x = 1.2 <= reach_x(0.75) = 1.4263) CA_1, D = 3: actions 2, 1, 0 get 0, -1/3, -2/3;
    # far (x = 1.6): CA_2, f = 4: actions 2, 3 get 0
    np.testing.assert_allclose(assign_zone(r, 2, near, 3), [-2 / 3, -1 / 3, 0, -1, 0, 0], rtol=0, atol=1e-7)
    assert assign_zone(r, 2, far, 3).tolist() == [-1, -1, 0, 0, 0, 0]


@pytest.mark.parametrize("p,levels", [(50, None), (7, None), (60, None), (50, 3)])
def test_batched_equals_the_reference(p, levels):
    rng = np.random.default_rng(p)
    e, t_len = 300, 50
    tables = rng.random((e, t_len, p))
    if levels:  # few distinct values: many ties among candidates and among nomination counts
        tables = np.round(tables * levels) / levels
    first = rng.integers(5, 60, e)  # some episodes never succeed
    rewards = np.where(np.arange(t_len)[None] >= first[:, None], 0.0, -1.0).astype(np.float32)
    rewards[rng.random((e, t_len)) < 0.05] = 0.0
    r01 = converted_rewards(rewards)
    cand = key_action_candidates_batch(tables, r01)
    keys = detect_key_actions(tables, r01, min_nominations=2)
    ca1, cred1 = assign_ca1_batch(rewards, keys, 5)
    ca2, cred2 = assign_ca2_batch(rewards, keys)
    ca2o, cred2o = assign_ca2_batch(rewards, keys, offset_length=3)
    d = differential_tables(tables)
    for n in range(e):
        np.testing.assert_array_equal(d[n], differential_table(tables[n]))
        ref = key_action_candidates(tables[n], r01[n])
        assert {i: int(cand[n, i]) for i in np.flatnonzero(cand[n] >= 0)} == ref
        k = detect_key_action(tables[n], r01[n])
        assert keys[n] == (-1 if k is None else k)
        if k is None:
            assert (ca1[n] == rewards[n]).all() and not cred1[n].any() and not cred2[n].any()
            assert (ca2[n] == rewards[n]).all() and (ca2o[n] == rewards[n]).all() and not cred2o[n].any()
            continue
        np.testing.assert_array_equal(ca1[n], assign_ca1(rewards[n], k, 5))
        np.testing.assert_array_equal(ca2[n], assign_ca2(rewards[n], k))
        np.testing.assert_array_equal(ca2o[n], assign_ca2(rewards[n], k, offset_length=3))
        assert np.flatnonzero(cred1[n]).tolist() == ca1_steps(k, 5).tolist()
        assert np.flatnonzero(cred2[n]).tolist() == ca2_steps(rewards[n], k).tolist()
        assert np.flatnonzero(cred2o[n]).tolist() == ca2_steps(rewards[n], k, offset_length=3).tolist()
