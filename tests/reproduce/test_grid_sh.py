"""scripts/grid.sh's frozen code: which commit a new grid folder freezes. The real script, a real
git worktree of this checkout, and a stand-in `ka` in the worktree's venv (what `start` launches),
so no training starts."""

import os
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def git(*args) -> str:
    return subprocess.run(["git", "-C", str(ROOT), *args], check=True, capture_output=True, text=True).stdout.strip()


def start(grid: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "GRID": str(grid)}
    return subprocess.run(
        ["bash", str(ROOT / "scripts" / "grid.sh"), "start"], env=env, capture_output=True, text=True, timeout=60
    )


@pytest.fixture
def worktree(tmp_path):
    """A detached worktree of this checkout's first parent (not HEAD: the test tells the two apart)
    at tmp/code, where grid.sh looks for the frozen code of tmp/paper."""
    if not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    parent = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "--verify", "-q", "HEAD~1"], capture_output=True, text=True
    )
    if parent.returncode != 0:
        pytest.skip("a shallow clone: HEAD has no parent here")
    commit = parent.stdout.strip()
    code = tmp_path / "code"
    git("worktree", "add", "--detach", str(code), commit)
    ka = code / ".venv" / "bin" / "ka"
    ka.parent.mkdir(parents=True)
    ka.write_text("#!/bin/sh\nexit 0\n")
    ka.chmod(0o755)
    yield code, commit
    git("worktree", "remove", "--force", str(code))


def test_a_new_grid_folder_freezes_the_commit_of_the_worktree_beside_it(tmp_path, worktree):
    code, commit = worktree
    r = start(tmp_path / "paper")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "paper" / "code.commit").read_text().strip() == commit != git("rev-parse", "HEAD")
    assert f"started from {code} at {commit[:12]}" in r.stdout


def test_a_code_folder_that_is_no_worktree_is_refused_and_nothing_frozen(tmp_path):
    (tmp_path / "code").mkdir()
    r = start(tmp_path / "paper")
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        f"grid: {tmp_path / 'code'} is not a git worktree (no commit to freeze): remove it and start again"
    ]
    assert not (tmp_path / "paper" / "code.commit").exists()
