import json

import numpy as np
import pytest
import safetensors.numpy as safetensors_numpy
from conftest import ka, tiny_dataset

from kaoffline.collect import CollectConfig, collect
from kaoffline.data import read_frames
from kaoffline.predictor import episodes_by_index, load_predictor, model_inputs, training_examples
from kaoffline.predictor.train import auroc, train_val_split


@pytest.fixture(scope="module")
def push_small(tmp_path_factory):
    out = tmp_path_factory.mktemp("pred") / "push"
    collect(
        CollectConfig(env_id="FetchPush-v4", out=str(out), episodes=16, policy="scripted", noise_std=0.2, seed=0),
        progress=False,
    )
    return out


def fig4_labels(r01: np.ndarray, horizon: int) -> np.ndarray:
    """(E, T) converted rewards -> (E, T, horizon) labels, by the definition of Fig. 4: label[t, j] =
    r01[t + j], the last reward repeated past the episode end."""
    n_ep, t_len = r01.shape
    out = np.empty((n_ep, t_len, horizon), np.float32)
    for t in range(t_len):
        for j in range(horizon):
            out[:, t, j] = r01[:, min(t + j, t_len - 1)]
    return out


def test_training_examples_follow_fig4_and_hindsight_makes_successes(push_small):
    ep = episodes_by_index(read_frames(push_small))
    n_ep = len(ep["action"])
    x, y = training_examples(ep, horizon=10, hindsight=False)
    assert x.shape == (16 * 50, 25 + 3 + 4) and y.shape == (16 * 50, 10)
    r01 = (ep["next.reward"][0, :, 0] == 0).astype(np.float32)
    np.testing.assert_array_equal(y[:50, 0], r01)
    np.testing.assert_array_equal(y[49], np.full(10, r01[-1]))  # last reward repeated past the end
    # every step and offset of every episode, under the episode goal
    np.testing.assert_array_equal(
        y.reshape(n_ep, 50, 10), fig4_labels((ep["next.reward"][..., 0] == 0).astype(np.float32), 10)
    )
    np.testing.assert_array_equal(
        x.reshape(n_ep, 50, -1),
        np.concatenate([ep["observation.state"], ep["observation.desired_goal"], ep["action"]], axis=-1).astype(
            np.float32
        ),
    )
    xh, yh = training_examples(ep, horizon=10, hindsight=True)
    assert len(xh) == 2 * len(x)
    np.testing.assert_array_equal(xh[: len(x)], x)
    np.testing.assert_array_equal(yh[: len(x)], y)
    assert yh[len(x) :].reshape(16, 50, 10)[:, -1, 0].all()  # every relabelled episode ends in success
    # the hindsight half: the goal is the episode's final achieved goal, at every step
    nag = ep["next.observation.achieved_goal"].astype(np.float64)
    final = nag[:, -1]
    hx = xh[len(x) :].reshape(n_ep, 50, -1)
    np.testing.assert_array_equal(hx[..., :25], ep["observation.state"])
    np.testing.assert_array_equal(hx[..., 25:28], np.broadcast_to(final[:, None].astype(np.float32), (n_ep, 50, 3)))
    np.testing.assert_array_equal(hx[..., 28:], ep["action"])
    # its labels: success where the next achieved goal is within 0.05 of the final one
    d = np.sqrt(((nag - final[:, None]) ** 2).sum(axis=-1))
    assert (np.abs(d - 0.05) > 1e-6).all()  # none on the threshold, where float32 rounding could decide
    hind = fig4_labels((d <= 0.05).astype(np.float32), 10)
    assert 0 < hind.mean() < 1
    np.testing.assert_array_equal(yh[len(x) :].reshape(n_ep, 50, 10), hind)


def test_train_save_load_and_metrics(push_small, tmp_path):
    r = ka(
        "train",
        "predictor",
        "--dataset",
        push_small,
        "--out",
        tmp_path / "p",
        "--epochs",
        "2",
        "--horizon",
        "8",
        "--no-progress",
    )
    assert "AUROC" in r.stdout
    model = load_predictor(tmp_path / "p")
    cfg = json.loads((tmp_path / "p" / "config.json").read_text())
    assert (
        cfg["horizon"] == 8
        and cfg["source"]["env_id"] == "FetchPush-v4"
        and len(cfg["source"]["datasets"][0]["fingerprint"]) == 64
    )
    metrics = json.loads((tmp_path / "p" / "metrics.json").read_text())
    assert len(metrics["held_out"]["brier"]) == 8 and len(metrics["history"]["train_loss"]) == 2
    assert (tmp_path / "p" / "loss.png").stat().st_size > 1000
    f = read_frames(push_small)
    x = model_inputs(f["observation.state"], f["observation.desired_goal"], f["action"])[:5]
    again = load_predictor(tmp_path / "p").predict_table(x)
    np.testing.assert_array_equal(model.predict_table(x), again)
    assert again.shape == (5, 8)
    # the saved weights, run in numpy: (x - mean) / std, 4 tanh layers, a linear output, sigmoid
    w = safetensors_numpy.load_file(str(tmp_path / "p" / "model.safetensors"))
    h = (x.astype(np.float64) - w["in_mean"]) / w["in_std"]
    for i in (0, 2, 4, 6):
        h = np.tanh(h @ w[f"body.{i}.weight"].T.astype(np.float64) + w[f"body.{i}.bias"])
    logits = h @ w["body.8.weight"].T.astype(np.float64) + w["body.8.bias"]
    np.testing.assert_allclose(again, 1 / (1 + np.exp(-logits)), rtol=0, atol=1e-5)

    # held-out metrics, recomputed: the split `train_val_split` documents (a permutation by the seed,
    # its first round(n x val_fraction) episodes held out), their examples under the episode goal
    training = cfg["training"]
    ep = episodes_by_index(f)
    n_ep = len(ep["action"])
    order = np.random.default_rng(training["seed"]).permutation(n_ep)
    val = np.sort(order[: max(1, int(round(n_ep * training["val_fraction"])))])
    assert len(val) == 2 and metrics["held_out_episodes"] == 2
    np.testing.assert_array_equal(train_val_split(n_ep, training["val_fraction"], training["seed"])[1], val)
    x_val = (
        np.concatenate([ep["observation.state"][val], ep["observation.desired_goal"][val], ep["action"][val]], axis=-1)
        .astype(np.float32)
        .reshape(-1, 32)
    )
    y_val = fig4_labels((ep["next.reward"][val, :, 0] == 0).astype(np.float32), 8).reshape(-1, 8)
    p = model.predict_table(x_val).astype(np.float64)
    held = metrics["held_out"]
    np.testing.assert_allclose(held["brier"], ((p - y_val) ** 2).mean(axis=0), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(held["positive_rate"], y_val.mean(axis=0), rtol=1e-6)
    pairs = []
    for j in range(8):
        pos, neg = p[y_val[:, j] == 1, j], p[y_val[:, j] == 0, j]
        if not len(pos) or not len(neg):
            pairs.append(np.nan)
            continue
        wins = sum(1.0 if a > b else 0.5 if a == b else 0.0 for a in pos for b in neg)
        pairs.append(wins / (len(pos) * len(neg)))
    assert np.isfinite(pairs).sum() >= 4  # both classes held out at most offsets: the AUROC check bites
    np.testing.assert_allclose(held["auroc"], pairs, rtol=1e-9, atol=1e-12, equal_nan=True)


def test_auroc():
    assert auroc(np.array([0.1, 0.2, 0.8, 0.9]), np.array([0, 0, 1, 1])) == 1.0
    assert auroc(np.array([0.5, 0.5]), np.array([0, 1])) == 0.5
    assert np.isnan(auroc(np.array([0.1, 0.2]), np.array([1, 1])))
    # by hand: positives .35, .8 against negatives .1, .4: .35 > .1, .35 < .4, .8 > both -> 3 / 4
    assert auroc(np.array([0.1, 0.4, 0.35, 0.8]), np.array([0, 0, 1, 1])) == pytest.approx(0.75, abs=1e-12)
    # positives .5, .9 against negatives .2, .5: 1 + 1/2 (the tie) + 1 + 1 -> 3.5 / 4
    assert auroc(np.array([0.2, 0.5, 0.5, 0.9]), np.array([0, 1, 0, 1])) == pytest.approx(0.875, abs=1e-12)


@pytest.mark.parametrize(
    "mutate, words",
    [
        (lambda ep, f: ep["next.reward"].__setitem__(slice(0, 3), 0.5), ["next.reward", "two values"]),
        (lambda ep, f: ep["observation.state"].__setitem__((4, 2), np.nan), ["observation.state", "NaN"]),
        (lambda ep, f: (f.pop("action"), ep.pop("action")), ["action"]),
    ],
)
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
