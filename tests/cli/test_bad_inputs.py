from pathlib import Path

import pytest

from conftest import ka, tree_bytes


def _one_line_error(r, *words):
    assert r.returncode != 0
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.stderr
    for w in words:
        assert w in lines[0], lines[0]


@pytest.fixture(scope="module")
def existing(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("bad") / "push"
    ka("collect", "--env", "FetchPush-v4", "--episodes", "3", "--out", out, "--no-progress")
    return out


def test_unknown_env_id(tmp_path):
    _one_line_error(ka("collect", "--env", "FetchFly-v9", "--episodes", "2", "--out", tmp_path / "x", check=False), "FetchFly-v9")
    assert not (tmp_path / "x").exists()


def test_zone_on_an_env_without_zones(tmp_path):
    _one_line_error(ka("collect", "--env", "FetchPush-v4", "--zone", "far", "--episodes", "2", "--out", tmp_path / "x",
                       check=False), "zone", "FetchPush-v4")


@pytest.mark.parametrize("n", ["0", "-3"])
def test_non_positive_episode_count(tmp_path, n):
    _one_line_error(ka("collect", "--env", "FetchPush-v4", "--episodes", n, "--out", tmp_path / "x", check=False), "--episodes")


def test_output_of_another_env_is_refused_and_kept(existing):
    before = tree_bytes(existing)
    _one_line_error(ka("collect", "--env", "FetchSlide-v4", "--episodes", "5", "--out", existing, check=False), "env_id", str(existing))
    assert tree_bytes(existing) == before


def test_folder_that_is_not_a_dataset_is_refused(tmp_path):
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "todo.txt").write_text("mine")
    _one_line_error(ka("collect", "--env", "FetchPush-v4", "--episodes", "2", "--out", tmp_path / "notes", check=False), "refusing")
    assert (tmp_path / "notes" / "todo.txt").read_text() == "mine"


def test_unwritable_folder(tmp_path):
    (tmp_path / "a-file").write_text("x")
    _one_line_error(ka("collect", "--env", "FetchPush-v4", "--episodes", "2", "--out", tmp_path / "a-file" / "out", check=False), "a-file")


def test_corrupt_mcap(tmp_path, existing):
    ka("convert", existing, tmp_path / "good.mcap")
    data = (tmp_path / "good.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) // 2])
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all")
    for name in ("cut.mcap", "junk.mcap"):
        _one_line_error(ka("convert", tmp_path / name, tmp_path / f"out-{name}", check=False), name)
        assert not (tmp_path / f"out-{name}").exists()


def test_convert_refuses_an_existing_destination(tmp_path, existing):
    ka("convert", existing, tmp_path / "one.mcap")
    before = (tmp_path / "one.mcap").read_bytes()
    _one_line_error(ka("convert", existing, tmp_path / "one.mcap", check=False), "already exists")
    assert (tmp_path / "one.mcap").read_bytes() == before
