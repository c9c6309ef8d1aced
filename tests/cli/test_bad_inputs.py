from pathlib import Path

import pytest
from conftest import ka, tree_bytes


def _one_line_error(r, *words):
    # the project's standard: exit 2 and one line naming the file or flag, the field and what was expected
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])


@pytest.fixture(scope="module")
def existing(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("bad") / "push"
    ka("collect", "--env", "FetchPush-v4", "--episodes", "3", "--out", out, "--no-progress")
    return out


def test_unknown_env_id(tmp_path):
    _one_line_error(
        ka("collect", "--env", "FetchFly-v9", "--episodes", "2", "--out", tmp_path / "x", check=False),
        "--env FetchFly-v9: unknown env id, expected one of FetchReach-v4, FetchPush-v4, FetchPickAndPlace-v4, "
        "FetchSlide-v4",
    )
    assert not (tmp_path / "x").exists()


def test_zone_on_an_env_without_zones(tmp_path):
    _one_line_error(
        ka(
            "collect", "--env", "FetchPush-v4", "--zone", "far", "--episodes", "2", "--out", tmp_path / "x", check=False
        ),
        "--zone far: FetchPush-v4 has no goal zones (only FetchSlide-v4)",
    )


@pytest.mark.parametrize("n", ["0", "-3"])
def test_non_positive_episode_count(tmp_path, n):
    _one_line_error(
        ka("collect", "--env", "FetchPush-v4", "--episodes", n, "--out", tmp_path / "x", check=False),
        f"--episodes {n}: expected a positive number of episodes",
    )
    assert not (tmp_path / "x").exists()


def test_output_of_another_env_is_refused_and_kept(existing):
    before = tree_bytes(existing)
    # both env ids are named: the one the folder holds and the one this run asked for
    _one_line_error(
        ka("collect", "--env", "FetchSlide-v4", "--episodes", "5", "--out", existing, check=False),
        f'{existing}: holds a dataset with env_id="FetchPush-v4", this run has env_id="FetchSlide-v4"; '
        "refusing to mix them (choose another --out)",
    )
    assert tree_bytes(existing) == before


def test_folder_that_is_not_a_dataset_is_refused(tmp_path):
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "todo.txt").write_text("mine")
    _one_line_error(
        ka("collect", "--env", "FetchPush-v4", "--episodes", "2", "--out", tmp_path / "notes", check=False),
        f"{tmp_path / 'notes'}: exists and is not a kaoffline dataset (no meta/kaoffline.json); refusing to overwrite",
    )
    assert (tmp_path / "notes" / "todo.txt").read_text() == "mine"


def test_unwritable_folder(tmp_path):
    (tmp_path / "a-file").write_text("x")
    _one_line_error(
        ka("collect", "--env", "FetchPush-v4", "--episodes", "2", "--out", tmp_path / "a-file" / "out", check=False),
        f"{tmp_path / 'a-file' / 'out'}: cannot create a folder here ({tmp_path / 'a-file'} is a file)",
    )


def test_corrupt_mcap(tmp_path, existing):
    ka("convert", existing, tmp_path / "good.mcap")
    data = (tmp_path / "good.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) // 2])
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all")
    for name in ("cut.mcap", "junk.mcap"):
        # the reader's own exception follows in parentheses; its wording is the mcap library's
        _one_line_error(
            ka("convert", tmp_path / name, tmp_path / f"out-{name}", check=False),
            f"{tmp_path / name}: not a readable MCAP file (",
        )
        assert not (tmp_path / f"out-{name}").exists()


def test_convert_refuses_an_existing_destination(tmp_path, existing):
    ka("convert", existing, tmp_path / "one.mcap")
    before = (tmp_path / "one.mcap").read_bytes()
    _one_line_error(
        ka("convert", existing, tmp_path / "one.mcap", check=False),
        f"{tmp_path / 'one.mcap'}: already exists; refusing to overwrite",
    )
    assert (tmp_path / "one.mcap").read_bytes() == before
