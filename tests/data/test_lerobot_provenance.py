"""What LeRobot's dataset tools make of a kaoffline dataset stays one: merge, split and
delete_episodes drop meta/kaoffline.json, and the provenance info.json's features carry
(kaoffline.data.provenance) is enough for `ka info`, `ka train predictor` and `ka annotate`.

The commands are called as the CLI calls them, in this process (a subprocess each would import
torch again); one `ka info` and one `ka card --from` run as real subprocesses.
"""

import json
import shutil

import numpy as np
import pytest
from conftest import ka, load_lerobot

from kaoffline.data import DataError, read_frames, read_info, read_provenance
from kaoffline.data.provenance import CARRIER

REACH = "FetchReach-v4"


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """Collected FetchReach a (2 episodes, seed 1) and b (3, seed 2), a predictor trained on a, and
    both annotated with it (ca1); FetchSlide near and far (1 episode each)."""
    from kaoffline.annotate import AnnotateConfig, annotate_dataset
    from kaoffline.collect import CollectConfig, collect
    from kaoffline.predictor.run import train_predictor
    from kaoffline.predictor.train import TrainConfig

    root = tmp_path_factory.mktemp("prov")
    out = {"root": root}
    for name, episodes, seed, env, zone in (
        ("a", 2, 1, REACH, "all"),
        ("b", 3, 2, REACH, "all"),
        ("near", 1, 5, "FetchSlide-v4", "near"),
        ("far", 1, 6, "FetchSlide-v4", "far"),
    ):
        out[name] = root / name
        collect(
            CollectConfig(env_id=env, zone=zone, out=str(out[name]), episodes=episodes, policy="random", seed=seed),
            progress=False,
        )
    out["pred"] = root / "pred"
    train_predictor([str(out["a"])], str(out["pred"]), TrainConfig(horizon=50, epochs=1))
    for name in "ab":
        out[f"{name}-ca1"] = root / f"{name}-ca1"
        annotate_dataset(str(out[name]), str(out["pred"]), str(out[f"{name}-ca1"]), AnnotateConfig(strategy="ca1"))
    return out


def _lerobot(root):
    return load_lerobot(root)


def _annotate(src, pred, out):
    from kaoffline.annotate import AnnotateConfig, annotate_dataset

    return annotate_dataset(str(src), str(pred), str(out), AnnotateConfig(strategy="ca1"))


def _annotation_columns(root) -> dict[str, np.ndarray]:
    names = [k for k in read_info(root)["features"] if k.startswith("annotation.")]
    assert names, root
    return {k: v for k, v in read_frames(root, columns=names).items() if k.startswith("annotation.")}


def _episode_rows(root, episodes: list[int]) -> np.ndarray:
    ep = read_frames(root, columns=["action"])["episode_index"]
    return np.flatnonzero(np.isin(ep, episodes))


def _assert_ours(edited, sources: list[tuple], episodes: int, tmp_path, pred) -> None:
    """`edited`, a LeRobot tool's output of (annotated source, its episode indices) pieces in order,
    reads as ours: `ka info`, `ka train predictor` and `ka annotate` work on it, the annotation
    equal to the sources' annotation of the same episodes."""
    from kaoffline.evaluate.info import describe
    from kaoffline.predictor.run import train_predictor
    from kaoffline.predictor.train import TrainConfig

    assert not (edited / "meta/kaoffline.json").exists()  # what LeRobot's tools drop
    text = describe(edited)
    assert f"kaoffline collected dataset of **{REACH}**" in text
    assert f"- episodes: {episodes}, frames: {50 * episodes}" in text
    assert "provenance rebuilt from `meta/info.json`" in text and "not carried: zone, behaviour_policy, seed" in text
    meta = read_provenance(edited)
    assert meta["env_id"] == REACH and meta["rebuilt_from"] == "meta/info.json" and "seed" not in meta
    assert meta["sim_state"]["names"] == read_provenance(sources[0][0])["sim_state"]["names"]

    summary = train_predictor([str(edited)], str(tmp_path / "pred"), TrainConfig(horizon=50, epochs=1))
    cfg = json.loads((tmp_path / "pred/config.json").read_text())
    assert cfg["env_id"] == REACH and cfg["source"]["datasets"][0]["episodes"] == episodes, summary

    got = _annotate(edited, pred, tmp_path / "annotated")
    assert got["episodes"] == episodes
    ours = _annotation_columns(tmp_path / "annotated")
    for k, v in ours.items():
        want = np.concatenate([_annotation_columns(src)[k][_episode_rows(src, eps)] for src, eps in sources])
        np.testing.assert_allclose(v, want, rtol=0, atol=1e-6, err_msg=k)
    out = read_provenance(tmp_path / "annotated")
    assert out["kind"] == "annotated" and out["env_id"] == REACH and out["rebuilt_from"] == "meta/info.json"
    assert "annotated dataset of **FetchReach-v4**" in describe(tmp_path / "annotated")


def test_a_lerobot_merge_of_two_collected_datasets_is_ours(made, tmp_path):
    from lerobot.datasets import dataset_tools as dt

    a, b = made["a"], made["b"]
    dt.merge_datasets([_lerobot(a), _lerobot(b)], "kaoffline/merged", output_dir=tmp_path / "merged")
    # measured: info.json's top-level fields are LeRobot's again, each feature's dict (ours included) kept
    info = read_info(tmp_path / "merged")
    assert info["features"][CARRIER] == read_info(a)["features"][CARRIER]
    assert info["features"][CARRIER]["info"]["kaoffline"]["env_id"] == REACH
    _assert_ours(tmp_path / "merged", [(made["a-ca1"], [0, 1]), (made["b-ca1"], [0, 1, 2])], 5, tmp_path, made["pred"])


def test_a_lerobot_split_is_ours(made, tmp_path):
    from lerobot.datasets import dataset_tools as dt

    dt.split_dataset(_lerobot(made["b"]), {"first": [0], "rest": [1, 2]}, output_dir=tmp_path / "split")
    _assert_ours(tmp_path / "split/rest", [(made["b-ca1"], [1, 2])], 2, tmp_path, made["pred"])


def test_a_lerobot_delete_episodes_is_ours(made, tmp_path):
    from lerobot.datasets import dataset_tools as dt

    dt.delete_episodes(_lerobot(made["b"]), [1], output_dir=tmp_path / "kept", repo_id="kaoffline/kept")
    _assert_ours(tmp_path / "kept", [(made["b-ca1"], [0, 2])], 2, tmp_path, made["pred"])


def test_annotated_datasets_merge_only_with_the_same_annotation(made, tmp_path):
    from lerobot.datasets import dataset_tools as dt

    from kaoffline.annotate import AnnotateConfig, annotate_dataset
    from kaoffline.evaluate.info import describe

    merged = tmp_path / "merged"
    dt.merge_datasets([_lerobot(made["a-ca1"]), _lerobot(made["b-ca1"])], "kaoffline/m", output_dir=merged)
    meta, src = read_provenance(merged), read_provenance(made["a-ca1"])
    assert meta["kind"] == "annotated" and meta["annotation"]["predictor"] == {
        "sha256": src["annotation"]["predictor"]["sha256"]
    }
    assert "summary" not in meta["annotation"]  # each source's counts are of its own episodes
    keys = sum(int(_annotation_columns(made[f"{x}-ca1"])["annotation.orig.key_action"].sum()) for x in "ab")
    assert f"- goal variant `orig`: {keys} key actions" in describe(merged)

    # the same predictor with other settings: the carried annotations differ, and LeRobot's merge refuses
    other = tmp_path / "b-other"
    annotate_dataset(str(made["b"]), str(made["pred"]), str(other), AnnotateConfig(strategy="ca1", min_nominations=1))
    with pytest.raises(ValueError, match="Same features is expected"):
        dt.merge_datasets([_lerobot(made["a-ca1"]), _lerobot(other)], "kaoffline/m2", output_dir=tmp_path / "m2")
    assert not (tmp_path / "m2").exists()

    # a source annotated with other settings named as a merge's source: one line, nothing written
    with pytest.raises(DataError) as e:
        _card_from(merged, [made["a-ca1"], other])
    assert str(e.value).startswith("field 'annotation.min_nominations' differs between the sources (2 in ")
    assert "annotate the merged collected datasets again" in str(e.value) and "\n" not in str(e.value)
    assert not (merged / "meta/kaoffline.json").exists()


def _card_from(root, sources, zone=None) -> None:
    """`ka card ROOT --from S ... [--zone Z]` in this process, its error raised."""
    from kaoffline.cli import share_cmd
    from kaoffline.cli.main import build_parser

    argv = ["card", str(root), *[x for s in sources for x in ("--from", str(s))]] + (["--zone", zone] if zone else [])
    share_cmd.run(build_parser().parse_args(argv))


def test_card_from_rebuilds_the_provenance_of_a_merge_from_its_sources(made, tmp_path):
    from lerobot.datasets import dataset_tools as dt

    from kaoffline.evaluate.info import describe

    a, b = tmp_path / "old-a", tmp_path / "old-b"
    for src, dst in ((made["a"], a), (made["b"], b)):  # as written before info.json carried anything
        shutil.copytree(src, dst)
        info = json.loads((dst / "meta/info.json").read_text())
        del info["features"][CARRIER]["info"]
        (dst / "meta/info.json").write_text(json.dumps(info, indent=4))
    merged = tmp_path / "merged"
    dt.merge_datasets([_lerobot(a), _lerobot(b)], "kaoffline/m", output_dir=merged)
    with pytest.raises(DataError, match=r"merged: a LeRobot dataset, but not a kaoffline one .* --from SOURCE"):
        describe(merged)
    with pytest.raises(DataError, match="not a kaoffline one"):
        read_provenance(merged)

    with pytest.raises(DataError, match=r"holds 5 episodes, not the 2 of .*old-a in that order"):
        _card_from(merged, [a])
    with pytest.raises(DataError, match=r"its actions differ from those of .*old-b, .*old-a in that order"):
        _card_from(merged, [b, a])  # 5 episodes of 50 frames either way
    assert not (merged / "meta/kaoffline.json").exists()

    r = ka("card", merged, "--from", a, "--from", b)
    assert r.stdout.strip() == str(merged / "README.md")
    meta = read_provenance(merged)
    src = read_provenance(made["a"])
    assert meta["seed"] == [1, 2] and meta["behaviour_policy"] == src["behaviour_policy"]
    assert meta["env_id"] == REACH and meta["zone"] == "all" and meta["packages"] == src["packages"]
    assert [(r["path"], r["episodes"]) for r in meta["rebuilt_from"]] == [(str(a), 2), (str(b), 3)]
    text = ka("info", merged).stdout
    assert f"dataset of **{REACH}**" in text and "seed [1, 2]" in text and "- episodes: 5, frames: 250" in text
    assert f"rebuilt from the merged sources `{a}` (2 episodes), `{b}` (3 episodes)" in text


def test_sources_that_disagree_are_asked_for_in_one_line(made, tmp_path):
    from lerobot.datasets import dataset_tools as dt

    near, far = made["near"], made["far"]
    merged = tmp_path / "slide"
    dt.merge_datasets([_lerobot(near), _lerobot(far)], "kaoffline/s", output_dir=merged)  # zone is not carried
    assert read_info(merged)["total_episodes"] == 2 and read_provenance(merged)["env_id"] == "FetchSlide-v4"
    with pytest.raises(DataError) as e:
        _card_from(merged, [near, far])
    assert str(e.value) == (
        f'field \'zone\' differs between the sources ("near" in {near}, "far" in {far}); '
        "name the merged dataset's goal zone with --zone"
    )
    assert not (merged / "meta/kaoffline.json").exists()
    _card_from(merged, [near, far], zone="all")
    meta = read_provenance(merged)
    assert meta["zone"] == "all" and meta["seed"] == [5, 6] and meta["env_id"] == "FetchSlide-v4"

    # a source of another env: an error naming the field, no flag can set it
    with pytest.raises(
        DataError,
        match=r"^field 'env_id' differs between the sources \(\"FetchSlide-v4\" in .*\"FetchReach-v4\" in .*; "
        "one dataset holds the frames of one setup$",
    ):
        _card_from(merged, [near, made["a"]])
    with pytest.raises(DataError, match="^--zone middle: expected one of all, near, far$"):
        _card_from(merged, [near, far], zone="middle")


def test_datasets_without_the_carried_fields_read_as_before():
    from pathlib import Path

    for root in sorted(Path(__file__).parents[2].glob("datasets/sample-*-ca1")):
        meta = read_provenance(root)
        assert "rebuilt_from" not in meta and meta["annotation"]["strategy"] == "ca1"
        assert "info" not in read_info(root)["features"][CARRIER]
