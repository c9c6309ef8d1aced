"""The pure part of a rendered episode: the tracked P / dP against the table read by hand, the
marks from the annotation columns, and frames whose flags are where the marks are."""

import numpy as np
import pytest

from kaoffline.render.core import MARKS, EpisodeMarks, Painter, episode_marks, tracked_reward


def test_tracked_reward_reads_the_table_along_the_last_success():
    rng = np.random.default_rng(0)
    t_len, p = 8, 3
    table = rng.random((t_len, p))
    success = np.array([0, 0, 0, 1, 1, 0, 0, 0], bool)  # last success: reward 4
    P, dP, i = tracked_reward(table, success)
    assert i == 4
    for t in range(t_len):
        j = 4 - t
        want = table[t, j] if 0 <= j < p else np.nan  # input t predicts rewards t .. t + p - 1
        np.testing.assert_equal(P[t], want)
        prev = table[t - 1, j + 1] if t >= 1 and 0 <= j and j + 1 < p else None
        np.testing.assert_equal(dP[t], table[t, j] - prev if prev is not None else np.nan)
    assert np.isnan(P[:2]).all() and np.isfinite(P[2:5]).all() and np.isnan(P[5:]).all()  # p = 3: t = 2, 3, 4
    # no success: the last reward is followed
    assert tracked_reward(table, np.zeros(t_len, bool))[2] == t_len - 1


def _episode(t_len=10):
    ep = {
        "observation.desired_goal": np.tile(np.float32([1.3, 0.8, 0.42]), (t_len, 1)),
        "next.observation.achieved_goal": np.tile(np.float32([1.0, 0.7, 0.42]), (t_len, 1)),
        "next.reward": -np.ones((t_len, 1), np.float32),
        "complementary_info.contact": np.zeros((t_len, 1), bool),
    }
    ep["next.reward"][6:] = 0
    ep["complementary_info.contact"][[2, 3, 5]] = True
    for v, key, dec in (("orig", 4, 3), ("final", 1, None)):
        ep[f"annotation.{v}.key_action"] = (np.arange(t_len) == key)[:, None]
        ep[f"annotation.{v}.predicted_reward"] = np.linspace(0, 1, t_len * 4, dtype=np.float32).reshape(t_len, 4)
        if dec is not None:
            ep[f"annotation.{v}.decisive"] = (np.arange(t_len) == dec)[:, None]
    return ep


def test_marks_come_from_the_annotation_columns():
    m = episode_marks(_episode(), 7)
    assert m.steps == {"key action": 4, "decisive step": 3, "last contact": 5}
    assert m.success.tolist() == [False] * 6 + [True] * 4 and m.reward_index == 9
    np.testing.assert_array_equal(m.goal, np.float32([1.3, 0.8, 0.42]))
    f = episode_marks(_episode(), 7, "final")
    # the final goal is the last achieved one: every reward is a success under it
    assert f.steps == {"key action": 1, "last contact": 5} and f.success.all()
    np.testing.assert_array_equal(f.goal, np.float32([1.0, 0.7, 0.42]))
    bare = {k: v for k, v in _episode().items() if not k.startswith("annotation.")}
    b = episode_marks(bare, 0)
    assert b.p is None and b.steps == {"last contact": 5}


@pytest.mark.parametrize("size", [64, 160])
def test_a_marked_frame_differs_from_its_neighbours_where_the_flag_is_drawn(size):
    marks = episode_marks(_episode(), 7)
    painter = Painter(marks, size)
    picture = np.full((size, size, 3), 128, np.uint8)
    frames = {t: painter.frame(picture, t) for t in range(marks.length + 1)}
    b = painter.border
    for name, t in marks.steps.items():
        edge = frames[t][size - b : size, :, :]  # the bottom border of the picture (no text there)
        assert (edge == MARKS[name]).all(), name
        for n in (t - 1, t + 1):
            if not marks.at(n):
                assert (frames[n][size - b : size] == 128).all()
    # the strip's cursor moves right with t, and the picture above the strip is left alone
    h = frames[0].shape[0]
    cols = [np.flatnonzero((frames[t][size + 1 : h].astype(int).sum(axis=2) == 60).all(axis=0)) for t in (0, 9)]
    assert cols[0].size and cols[1].size and cols[1].min() > cols[0].max()
    assert (frames[8][size // 2 : size - b] == 128).all()


def test_two_marks_on_one_step_are_nested_borders():
    ep = _episode()
    ep["annotation.orig.decisive"] = (np.arange(10) == 4)[:, None]  # on the key action
    marks = episode_marks(ep, 0)
    assert marks.at(4) == ["key action", "decisive step"]
    painter = Painter(marks, 96)
    f = painter.frame(np.zeros((96, 96, 3), np.uint8), 4)
    b = painter.border
    assert (f[96 - b : 96, 40] == MARKS["key action"]).all() and (f[96 - b - 2 : 96 - b, 40] == 0).all()
    assert (f[96 - 2 * b - 2 : 96 - b - 2, 40] == MARKS["decisive step"]).all()


def test_an_episode_without_annotation_is_drawn_without_p():
    m = EpisodeMarks(0, "orig", np.zeros(3), np.zeros(5, bool))
    frame = Painter(m, 64).frame(np.zeros((64, 64, 3), np.uint8), 5)
    assert frame.shape == (64 + 16, 64, 3)
