"""The README's first command, end to end, on a tiny budget (install skipped: the test env has it)."""

import os
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.slow
def test_quickstart_runs_the_whole_pipeline(tmp_path):
    env = {
        **os.environ,
        "KA_SKIP_INSTALL": "1",
        "OUT": str(tmp_path / "qs"),
        "EPISODES": "8",
        "PRED_EPOCHS": "1",
        "RL_EPOCHS": "1",
        "CYCLES": "2",
        "EVAL_EPISODES": "10",
    }
    r = subprocess.run(["bash", str(ROOT / "scripts/quickstart.sh")], env=env, capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-3000:]
    report = (tmp_path / "qs/report/report.md").read_text()
    assert "| none (ca=none, her=final) | 1 |" in report and "| ca1 (ca=ca1, her=final) | 1 |" in report
    # the committed full-budget policy is evaluated beside them
    assert "| ca1-200ep | 10 |" in report
    # all three on the same 10 goals (`--seed 0`): compared paired by goal
    for pair in ("none - ca1", "none - ca1-200ep", "ca1 - ca1-200ep"):
        assert f"| {pair} | 10 | " in report, pair
    for png in ("curves.png", "dot_maps_none.png", "dot_maps_ca1.png", "dot_maps_ca1-200ep.png"):
        assert (tmp_path / "qs/report" / png).stat().st_size > 1000
