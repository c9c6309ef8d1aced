"""policies/: every committed policy is what its provenance says, loads without running code, and
runs through `ka eval` and `ka collect` from the checkout alone; the zoo's table is its folders'."""

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import ka

from kaoffline.policies.trained import read_policy

ROOT = Path(__file__).resolve().parents[2]
ZOO = sorted(p for p in (ROOT / "policies").iterdir() if (p / "provenance.json").is_file())


def test_the_zoo_holds_policies():
    assert ZOO, "policies/ holds no policy folder"


@pytest.mark.parametrize("folder", ZOO, ids=[p.name for p in ZOO])
def test_each_policy_is_its_provenance(folder):
    prov = json.loads((folder / "provenance.json").read_text())
    assert hashlib.sha256((folder / "policy.safetensors").read_bytes()).hexdigest() == prov["sha256"]
    cfg = json.loads((folder / "config.json").read_text())
    t = prov["train_config"]
    assert cfg["env_id"] == t["env_id"] and cfg["epoch"] == prov["epoch"] <= t["epochs"]
    policy = read_policy(folder, t["env_id"])  # the checked loader: shapes, finite weights, positive scales
    assert len(policy.weights) == 4
    ev = prov.get("evaluation")
    if ev is not None:
        assert ev["env_id"] == t["env_id"] and ev["zone"] == t["zone"] and ev["n_episodes"] == 1000
        assert ev["ci95"][0] <= ev["success_rate"] <= ev["ci95"][1]


def test_the_table_is_the_folders(tmp_path):
    r = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "zoo_table.py"), "--check"], capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr
    text = (ROOT / "policies" / "README.md").read_text()
    assert all(f"| `{p.name}` |" in text for p in ZOO)


def test_eval_and_collect_from_the_checkout_alone(tmp_path):
    folder = ZOO[0]
    env = json.loads((folder / "provenance.json").read_text())["train_config"]["env_id"]
    ka("eval", "--policy", folder, "--env", env, "--episodes", 20, "--seed", 7, "--out", tmp_path / "eval")
    summary = json.loads((tmp_path / "eval" / "eval.json").read_text())
    assert summary["n_episodes"] == 20 and summary["env_id"] == env
    ka("collect", "--policy", folder, "--env", env, "--episodes", 2, "--seed", 1, "--out", tmp_path / "data")
    assert (tmp_path / "data" / "meta" / "info.json").is_file()
    info = json.loads((tmp_path / "data" / "meta" / "info.json").read_text())
    assert info["total_episodes"] == 2
