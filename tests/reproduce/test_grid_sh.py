"""scripts/grid.sh's frozen code: which commit a new grid folder freezes. The real script, a real
git repository where the frozen worktree goes (its commit not this checkout's, so the two are told
apart), and a stand-in `ka` in its venv (what `start` launches), so no training starts."""

import os
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def start(grid: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "GRID": str(grid)}
    return subprocess.run(
        ["bash", str(ROOT / "scripts" / "grid.sh"), "start"], env=env, capture_output=True, text=True, timeout=60
    )


@pytest.fixture
def worktree(tmp_path):
    """A git repository of one commit of its own at tmp/code, where grid.sh looks for the frozen
    code of tmp/paper (grid.sh reads only its HEAD), with a stand-in `ka` in its venv."""
    code = tmp_path / "code"
    (code / ".venv" / "bin").mkdir(parents=True)
    ka = code / ".venv" / "bin" / "ka"
    ka.write_text("#!/bin/sh\nexit 0\n")
    ka.chmod(0o755)
    git = ["git", "-C", str(code), "-c", "user.name=t", "-c", "user.email=t@example.org"]
    subprocess.run([*git, "init", "-q"], check=True)
    subprocess.run([*git, "commit", "-q", "--allow-empty", "-m", "frozen"], check=True)
    commit = subprocess.run([*git, "rev-parse", "HEAD"], check=True, capture_output=True, text=True).stdout.strip()
    return code, commit


def test_a_new_grid_folder_freezes_the_commit_of_the_worktree_beside_it(tmp_path, worktree):
    code, commit = worktree
    r = start(tmp_path / "paper")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "paper" / "code.commit").read_text().strip() == commit
    assert f"started from {code} at {commit[:12]}" in r.stdout


def test_a_code_folder_that_is_no_worktree_is_refused_and_nothing_frozen(tmp_path):
    (tmp_path / "code").mkdir()
    r = start(tmp_path / "paper")
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        f"grid: {tmp_path / 'code'} is not a git worktree (no commit to freeze): remove it and start again"
    ]
    assert not (tmp_path / "paper" / "code.commit").exists()
