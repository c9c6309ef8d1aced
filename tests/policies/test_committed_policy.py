"""The committed full-budget FetchPush policy (the quickstart evaluates it): it is what its
provenance says, loads without running code, and pushes."""

import hashlib
import json
from pathlib import Path

from kaoffline.evaluate import evaluate_policy

POLICY = Path(__file__).resolve().parents[2] / "policies" / "fetchpush-ca1-200ep"


def test_the_weights_are_the_ones_its_provenance_names():
    prov = json.loads((POLICY / "provenance.json").read_text())
    assert hashlib.sha256((POLICY / "policy.safetensors").read_bytes()).hexdigest() == prov["sha256"]
    cfg = json.loads((POLICY / "config.json").read_text())
    assert cfg["env_id"] == prov["train_config"]["env_id"] == "FetchPush-v4" and cfg["epoch"] == prov["epoch"]
    assert prov["train_config"]["epochs"] == prov["epochs_trained"] == 200
    assert (POLICY / "policy.safetensors").stat().st_size < 1_000_000
    assert sorted(p.name for p in POLICY.iterdir()) == ["README.md", "config.json", "policy.safetensors", "provenance.json"]


def test_it_pushes(tmp_path):
    # other goals than its 1000-episode evaluation (seed 0): a random policy reaches ~5% of them
    s = evaluate_policy(str(POLICY), "FetchPush-v4", str(tmp_path / "eval"), episodes=30, seed=123)
    assert s["n_episodes"] == 30 and s["success_rate"] >= 0.8
