"""The notebook figures carry the decisive step of `ka annotate --decisive` (datasets/sample-slide-ca1)
and draw nothing for it on a dataset annotated without it (datasets/sample-push-ca1)."""

import json
from pathlib import Path

import numpy as np
import pytest
from matplotlib.collections import PathCollection
from matplotlib.lines import Line2D

from kaoffline.data import read_frames
from kaoffline.evaluate import figures
from kaoffline.plotting import pyplot

ROOT = Path(__file__).resolve().parents[2]
SLIDE, PUSH = ROOT / "datasets/sample-slide-ca1", ROOT / "datasets/sample-push-ca1"
LABEL = "decisive step (replay)"


@pytest.fixture(scope="module")
def slide():
    return figures.load_annotated(SLIDE)


@pytest.fixture(scope="module")
def push():
    return figures.load_annotated(PUSH)


@pytest.fixture(scope="module")
def slide_frames():
    return read_frames(
        SLIDE,
        columns=[
            "annotation.orig.decisive",
            "annotation.final.decisive",
            "annotation.orig.key_action",
            "observation.state",
            "observation.achieved_goal",
        ],
    )


@pytest.fixture(autouse=True)
def _close():
    yield
    pyplot().close("all")


def _stored(frames, name: str, episode: int):
    """The rows of one episode in index order (read_frames returns frames in index order)."""
    return frames[name][frames["episode_index"] == episode]


def _decisive_stored(frames, variant: str, episode: int):
    flags = _stored(frames, f"annotation.{variant}.decisive", episode)[:, 0].astype(bool)
    assert flags.sum() <= 1  # one decisive frame at most per episode
    return int(np.argmax(flags)) if flags.any() else None


def _marks(ax):
    """The artists of `ax` whose label names the decisive step."""
    return [a for a in [*ax.lines, *ax.collections] if str(a.get_label()).startswith(LABEL)]


def _card(variant: str) -> dict:
    meta = json.loads((SLIDE / "meta/kaoffline.json").read_text())
    return meta["annotation"]["summary"][variant]["decisive_accuracy"]


@pytest.mark.parametrize("variant", ["orig", "final"])
def test_episode_view_gives_the_stored_decisive_step(slide, slide_frames, variant):
    got, want = [], []
    for e in range(len(slide["episodes"]["episode_index"])):
        episode = int(slide["episodes"]["episode_index"][e, 0])
        got.append(figures.episode_view(slide, e, variant)["decisive"])
        want.append(_decisive_stored(slide_frames, variant, episode))
    assert got == want
    # as many decisive steps as the dataset card counts; under the episode goal some episodes have none
    if variant == "orig":
        assert None in got
    assert sum(d is not None for d in got) == _card(variant)["episodes"]


def test_episode_view_without_the_column_has_no_decisive_step(push):
    assert push["decisive"] == ()
    assert figures.decisive_steps(push) is None
    assert all(figures.episode_view(push, e)["decisive"] is None for e in range(len(push["episodes"]["episode_index"])))


def _with_and_without(ds, frames):
    """(row, d) of an episode with a key action and a decisive step, and a row with a key action and none."""
    rows = figures.successful_episodes(ds)
    steps = [_decisive_stored(frames, "orig", int(ds["episodes"]["episode_index"][e, 0])) for e in rows]
    with_d = next((int(e), d) for e, d in zip(rows, steps) if d is not None)
    without = next(int(e) for e, d in zip(rows, steps) if d is None)
    return with_d, without


def test_plots_mark_the_decisive_step(slide, slide_frames):
    (e, d), _ = _with_and_without(slide, slide_frames)
    view = figures.episode_view(slide, e)
    axes = figures.plot_tables(view)
    for ax in axes:
        (line,) = _marks(ax)
        assert isinstance(line, Line2D) and list(line.get_ydata()) == [d, d]  # row t = d of the table
    assert any(t.get_text().startswith(LABEL) for t in axes[1].get_legend().get_texts())
    for plot in (figures.plot_nominations, figures.plot_rewards):
        (line,) = _marks(plot(view))
        assert isinstance(line, Line2D) and list(line.get_xdata()) == [d, d]

    ax = figures.plot_trajectory(view)
    marks = {str(a.get_label()).rsplit(": ", 1)[1]: a for a in _marks(ax)}
    assert set(marks) == {"gripper", "object"} and all(isinstance(a, PathCollection) for a in marks.values())
    episode = int(slide["episodes"]["episode_index"][e, 0])
    gripper = _stored(slide_frames, "observation.state", episode)[d, 0:2]
    obj = _stored(slide_frames, "observation.achieved_goal", episode)[d, 0:2]
    np.testing.assert_array_equal(marks["gripper"].get_offsets()[0], gripper)
    np.testing.assert_array_equal(marks["object"].get_offsets()[0], obj)


def test_no_mark_where_the_episode_has_no_decisive_step(slide, slide_frames):
    _, e = _with_and_without(slide, slide_frames)
    view = figures.episode_view(slide, e)
    assert view["key"] is not None and view["decisive"] is None
    axes = [
        *figures.plot_tables(view),
        figures.plot_nominations(view),
        figures.plot_rewards(view),
        figures.plot_trajectory(view),
    ]
    assert not any(_marks(ax) for ax in axes)


def test_plots_without_the_column_draw_no_mark(push):
    for e in figures.successful_episodes(push)[:3]:
        view = figures.episode_view(push, int(e))
        axes = [
            *figures.plot_tables(view),
            figures.plot_nominations(view),
            figures.plot_rewards(view),
            figures.plot_trajectory(view),
        ]
        assert not any(_marks(ax) for ax in axes)
        assert any(str(a.get_label()).startswith("key action") for ax in axes for a in [*ax.lines, *ax.collections])
    ax = figures.plot_key_decisive_histogram(push)
    assert not ax.containers and "no decisive steps" in ax.get_title()
    assert len(figures.key_minus_decisive(push)) == 0


@pytest.mark.parametrize("variant", ["orig", "final"])
def test_key_decisive_histogram_counts(slide, variant):
    ax = figures.plot_key_decisive_histogram(slide, variant)
    (bars,) = ax.containers
    drawn = {round(b.get_x() + b.get_width() / 2): int(b.get_height()) for b in bars if b.get_height() > 0}
    # `ka annotate` counted key minus decisive when it wrote the sample (no episode there is at its
    # goal from the first step, so its counts cover every episode with both)
    assert _card(variant)["key_minus_decisive"] == {str(k): v for k, v in drawn.items()}
