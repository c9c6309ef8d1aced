import json

import numpy as np
import pytest

from conftest import ka, tiny_dataset
from kaoffline.collect import CollectConfig, collect
from kaoffline.data import read_frames
from kaoffline.predictor import episodes_by_index, load_predictor, model_inputs, training_examples
from kaoffline.predictor.train import auroc


@pytest.fixture(scope="module")
def push_small(tmp_path_factory):
    out = tmp_path_factory.mktemp("pred") / "push"
    collect(CollectConfig(env_id="FetchPush-v4", out=str(out), episodes=16, policy="scripted", noise_std=0.2, seed=0), progress=False)
    return out


def test_training_examples_follow_fig4_and_hindsight_makes_successes(push_small):
    ep = episodes_by_index(read_frames(push_small))
    x, y = training_examples(ep, horizon=10, hindsight=False)
    assert x.shape == (16 * 50, 25 + 3 + 4) and y.shape == (16 * 50, 10)
    r01 = (ep["next.reward"][0, :, 0] == 0).astype(np.float32)
    np.testing.assert_array_equal(y[:50, 0], r01)
    np.testing.assert_array_equal(y[49], np.full(10, r01[-1]))  # last reward repeated past the end
    xh, yh = training_examples(ep, horizon=10, hindsight=True)
    assert len(xh) == 2 * len(x)
    assert yh[len(x):].reshape(16, 50, 10)[:, -1, 0].all()  # every relabelled episode ends in success


def test_train_save_load_and_metrics(push_small, tmp_path):
    r = ka("train", "predictor", "--dataset", push_small, "--out", tmp_path / "p", "--epochs", "2", "--horizon", "8", "--no-progress")
    assert "AUROC" in r.stdout
    model = load_predictor(tmp_path / "p")
    cfg = json.loads((tmp_path / "p" / "config.json").read_text())
    assert cfg["horizon"] == 8 and cfg["source"]["env_id"] == "FetchPush-v4" and len(cfg["source"]["datasets"][0]["fingerprint"]) == 64
    metrics = json.loads((tmp_path / "p" / "metrics.json").read_text())
    assert len(metrics["held_out"]["brier"]) == 8 and len(metrics["history"]["train_loss"]) == 2
    assert (tmp_path / "p" / "loss.png").stat().st_size > 1000
    f = read_frames(push_small)
    x = model_inputs(f["observation.state"], f["observation.desired_goal"], f["action"])[:5]
    again = load_predictor(tmp_path / "p").predict_table(x)
    np.testing.assert_array_equal(model.predict_table(x), again)
    assert again.shape == (5, 8) and (again > 0).all() and (again < 1).all()


def test_auroc():
    assert auroc(np.array([0.1, 0.2, 0.8, 0.9]), np.array([0, 0, 1, 1])) == 1.0
    assert auroc(np.array([0.5, 0.5]), np.array([0, 1])) == 0.5
    assert np.isnan(auroc(np.array([0.1, 0.2]), np.array([1, 1])))


@pytest.mark.parametrize("mutate, words", [
    (lambda ep, f: ep["next.reward"].__setitem__(slice(0, 3), 0.5), ["next.reward", "two values"]),
    (lambda ep, f: ep["observation.state"].__setitem__((4, 2), np.nan), ["observation.state", "NaN"]),
    (lambda ep, f: (f.pop("action"), ep.pop("action")), ["action"]),
])
def test_bad_training_data_gives_one_line_errors(tmp_path, mutate, words):
    tiny_dataset(tmp_path / "bad", mutate)
    r = ka("train", "predictor", "--dataset", tmp_path / "bad", "--out", tmp_path / "p", "--no-progress", check=False)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    for w in words + [str(tmp_path / "bad")]:
        assert w in r.stderr
    assert not (tmp_path / "p").exists()


def test_existing_output_folder_is_refused(push_small, tmp_path):
    (tmp_path / "p").mkdir()
    (tmp_path / "p" / "keep.txt").write_text("x")
    r = ka("train", "predictor", "--dataset", push_small, "--out", tmp_path / "p", "--no-progress", check=False)
    assert r.returncode == 2 and "refusing" in r.stderr and (tmp_path / "p" / "keep.txt").exists()


def test_predict_table_equals_sigmoid_of_forward_in_any_chunking():
    import torch

    from kaoffline.predictor import PredictorConfig, RewardPredictor

    torch.manual_seed(0)
    model = RewardPredictor(PredictorConfig(horizon=6)).eval()
    rng = np.random.default_rng(0)
    model.set_normaliser(rng.normal(size=32), rng.random(32) + 0.5)
    x = rng.normal(size=(3, 50, 32)).astype(np.float32)
    with torch.no_grad():
        expected = torch.sigmoid(model(torch.as_tensor(x))).numpy()
    np.testing.assert_allclose(model.predict_table(x), expected, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(model.predict_table(x, batch=7), model.predict_table(x))
