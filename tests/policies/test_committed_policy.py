"""The committed full-budget FetchPush policy (the quickstart evaluates it): it is what its
provenance says, loads without running code, and pushes."""

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pytest

from kaoffline.evaluate import evaluate_policy

POLICY = Path(__file__).resolve().parents[2] / "policies" / "fetchpush-ca1-200ep"


def test_the_weights_are_the_ones_its_provenance_names():
    prov = json.loads((POLICY / "provenance.json").read_text())
    assert hashlib.sha256((POLICY / "policy.safetensors").read_bytes()).hexdigest() == prov["sha256"]
    cfg = json.loads((POLICY / "config.json").read_text())
    assert cfg["env_id"] == prov["train_config"]["env_id"] == "FetchPush-v4" and cfg["epoch"] == prov["epoch"]
    assert prov["train_config"]["epochs"] == prov["epochs_trained"] == 200
    assert (POLICY / "policy.safetensors").stat().st_size < 1_000_000
    assert sorted(p.name for p in POLICY.iterdir()) == [
        "README.md",
        "config.json",
        "policy.safetensors",
        "provenance.json",
    ]


def test_it_pushes(tmp_path):
    # other goals than its 1000-episode evaluation (seed 0): a random policy reaches ~5% of them
    s = evaluate_policy(str(POLICY), "FetchPush-v4", str(tmp_path / "eval"), episodes=30, seed=123)
    assert s["n_episodes"] == 30 and s["success_rate"] >= 0.8
    # the summary is the episodes' own: success is gymnasium-robotics' _is_success at the last step,
    # d < 0.05 strictly, with d the final object-goal distance stored beside it
    with np.load(tmp_path / "eval" / "episodes.npz", allow_pickle=False) as z:
        success, d = z["success"], z["final_distance"]
    assert success.shape == d.shape == (30,)
    at_threshold = np.abs(d - 0.05) < 1e-9  # float rounding could tip a distance this close either way
    np.testing.assert_array_equal(success[~at_threshold], (d < 0.05)[~at_threshold])
    k, n = int(success.sum()), len(success)
    assert (s["successes"], s["success_rate"]) == (k, pytest.approx(success.mean()))
    assert s["ci95"] == pytest.approx(_wilson(k, n), abs=1e-9)


def _wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval in counts form: (k + z^2/2 -+ z sqrt(k(n - k)/n + z^2/4)) / (n + z^2)."""
    half = z * math.sqrt(k * (n - k) / n + z * z / 4)
    return ((k + z * z / 2 - half) / (n + z * z), (k + z * z / 2 + half) / (n + z * z))


def test_the_wilson_reference_of_this_file():
    # Newcombe (1998), 8 of 10: 0.4902-0.9433; 0 of 10: (0, z^2 / (10 + z^2)) = (0, 0.277533)
    assert _wilson(8, 10) == pytest.approx((0.4902, 0.9433), abs=1e-4)
    assert _wilson(0, 10) == pytest.approx((0.0, 0.277533), abs=1e-6)
