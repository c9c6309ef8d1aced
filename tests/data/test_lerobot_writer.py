import numpy as np
import pytest
from conftest import load_lerobot

import kaoffline.data.layout as layout
import kaoffline.data.stats as stats
import kaoffline.data.writer as writer
from kaoffline.data import LeRobotWriter, collect_features, read_frames


def _episodes(n, start=0, t=50):
    rng = np.random.default_rng(start)
    feats = collect_features(25)
    eps = [
        {
            k: (
                rng.random((t, *v["shape"])) > 0.5
                if v["dtype"] == "bool"
                else rng.random((t, *v["shape"])).astype(np.float32)
            )
            for k, v in feats.items()
        }
        for _ in range(n)
    ]
    for ep in eps:  # the sparse reward the reader checks for
        ep["next.reward"] = -(ep["next.reward"] > 0.5).astype(np.float32)
    return eps


@pytest.mark.parametrize("crash_before", ["meta/info.json", "meta/stats.json"])
def test_crash_inside_an_append_then_resume_has_no_duplicate(tmp_path, monkeypatch, crash_before):
    root, feats = tmp_path / "ds", collect_features(25)
    w = LeRobotWriter(root, feats, "t/ds", meta={})
    w.append(_episodes(3, 0))
    real = writer.write_json_atomic  # the name the writer calls between its renames

    def dying(path, obj):
        if str(path).endswith(crash_before):
            raise KeyboardInterrupt  # stands in for kill -9 between two renames
        real(path, obj)

    monkeypatch.setattr(writer, "write_json_atomic", dying)
    with pytest.raises(KeyboardInterrupt):
        w.append(_episodes(2, 1))
    monkeypatch.setattr(writer, "write_json_atomic", real)
    committed = 3 if crash_before == "meta/info.json" else 5
    assert load_lerobot(root).num_episodes == committed
    w2 = LeRobotWriter.open_for_append(root, feats, "t/ds", meta={})
    w2.append(_episodes(2, 2))
    f = read_frames(root)
    assert np.bincount(f["episode_index"]).tolist() == [50] * (committed + 2)
    ds = load_lerobot(root)
    assert ds.num_episodes == committed + 2 and len(ds.hf_dataset) == 50 * (committed + 2)
    assert ds.meta.stats["action"]["count"][0] == 50 * (committed + 2)


def test_schema_info_and_stats_aggregation_equal_lerobots_own():
    from lerobot.datasets.compute_stats import aggregate_feature_stats
    from lerobot.datasets.feature_utils import create_empty_dataset_info, get_hf_features_from_features

    feats = {**collect_features(25), **layout.DEFAULT_FEATURES}
    assert layout.arrow_schema(feats).equals(get_hf_features_from_features(feats).arrow_schema, check_metadata=True)
    theirs = create_empty_dataset_info("v3.0", 25, layout.json_features(feats), use_videos=False).to_dict()
    assert layout.empty_info(feats) == theirs
    rng = np.random.default_rng(0)
    rows = [stats.episode_stats(rng.random((1, t, 4))) for t in (50, 20, 7)]
    rows = [{k: v[0] for k, v in r.items()} for r in rows]
    ours, ref = stats.aggregate_feature(rows), aggregate_feature_stats(rows)
    assert ours.keys() == ref.keys()
    for k in ref:
        np.testing.assert_allclose(ours[k], ref[k], rtol=1e-12, err_msg=k)


QUANTILE_KEYS = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}  # LeRobot's DEFAULT_QUANTILES


def _stat_episodes() -> list[np.ndarray]:
    """Episodes (T, 5) of float32 values: uniform, ties (rounded), one outlier, a constant column,
    negatives; lengths 50, 7, 2 and 1."""
    rng = np.random.default_rng(3)
    out = []
    for t in (50, 7, 2, 1):
        x = np.stack(
            [
                rng.random(t),
                np.round(rng.random(t) * 4) / 4,
                rng.standard_normal(t),
                np.full(t, 0.25),
                -10 * rng.random(t),
            ],
            axis=1,
        )
        x[t // 2, 2] = 40.0
        out.append(x.astype(np.float32))
    return out


def test_episode_stats_quantiles_are_numpys_linear_quantiles():
    from kaoffline.data.stats import episode_stats, per_episode_stats

    # hand-worked, T = 10 values 0..9: the linear quantile at q sits at position q * (T - 1) = 9q
    s = episode_stats(np.arange(10, dtype=np.float32).reshape(1, 10, 1))
    assert set(s) == {"min", "max", "mean", "std", "count", *QUANTILE_KEYS}
    got = [float(s[k][0, 0]) for k in QUANTILE_KEYS]
    np.testing.assert_allclose(got, [0.09, 0.9, 4.5, 8.1, 8.91], rtol=0, atol=1e-12)
    assert float(s["mean"][0, 0]) == 4.5 and s["count"].tolist() == [[10]]
    np.testing.assert_allclose(s["std"][0, 0], np.sqrt(8.25), rtol=1e-15)  # population std: (10^2 - 1) / 12

    episodes = _stat_episodes()
    lengths = [len(x) for x in episodes]
    per_ep = per_episode_stats(np.concatenate(episodes), lengths)
    batched = episode_stats(np.stack([episodes[0], episodes[0][::-1]]))  # one (E, T, D) call, two episodes
    for e, x in enumerate(episodes):
        x64 = x.astype(np.float64)
        tol = 4 * np.finfo(np.float64).eps * np.abs(x64).max()
        for k, q in QUANTILE_KEYS.items():
            np.testing.assert_allclose(
                per_ep[k][e], np.quantile(x64, q, axis=0, method="linear"), rtol=0, atol=tol, err_msg=f"episode {e} {k}"
            )
        np.testing.assert_array_equal(per_ep["min"][e], x64.min(axis=0))
        np.testing.assert_array_equal(per_ep["max"][e], x64.max(axis=0))
        np.testing.assert_allclose(per_ep["mean"][e], x64.mean(axis=0), rtol=1e-14, atol=tol)
        np.testing.assert_allclose(per_ep["std"][e], x64.std(axis=0), rtol=1e-12, atol=tol)
        assert per_ep["count"][e].tolist() == [len(x)]
    for k, q in QUANTILE_KEYS.items():  # the order of an episode's frames does not matter
        want = np.quantile(episodes[0].astype(np.float64), q, axis=0)
        np.testing.assert_allclose(batched[k], [want, want], rtol=0, atol=1e-12, err_msg=k)


def test_episode_stats_quantiles_against_lerobots_compute_episode_stats():
    """LeRobot's quantiles come from a 5000-bin histogram over [min, max] (RunningQuantileStats): for
    q it takes the first bin whose cumulative count reaches q * T, the bin of the sorted sample
    v[ceil(qT) - 1], and interpolates inside it, so its value is within one bin width w of that sample.
    numpy's linear quantile lies in [v[lo], v[lo + 1]], lo = floor(q (T - 1)), and ceil(qT) - 1 is lo
    or lo + 1: the two differ by at most v[lo + 1] - v[lo] + w. LeRobot keeps float32 data in float32
    (its bin edges too), hence a few float32 roundings of the values' magnitude on top. Episodes of
    one frame: LeRobot gives the mean, which is the frame."""
    from lerobot.datasets.compute_stats import compute_episode_stats

    from kaoffline.data.stats import per_episode_stats

    episodes = _stat_episodes()
    ours = per_episode_stats(np.concatenate(episodes), [len(x) for x in episodes])
    checked = 0
    for e, x in enumerate(episodes):
        theirs = compute_episode_stats({"x": x}, {"x": {"dtype": "float32", "shape": (x.shape[1],), "names": None}})[
            "x"
        ]
        assert set(QUANTILE_KEYS) <= set(theirs)
        v = np.sort(x.astype(np.float64), axis=0)
        t_len = len(v)
        w = (v[-1] - v[0]) / 5000
        slack = 4 * np.finfo(np.float32).eps * np.abs(v).max(axis=0)
        np.testing.assert_array_equal(ours["min"][e], np.asarray(theirs["min"], np.float64))
        np.testing.assert_array_equal(ours["max"][e], np.asarray(theirs["max"], np.float64))
        for k, q in QUANTILE_KEYS.items():
            lo = int(np.floor(q * (t_len - 1)))
            hi = min(lo + 1, t_len - 1)
            bound = v[hi] - v[lo] + w + slack
            diff = np.abs(ours[k][e] - np.asarray(theirs[k], np.float64))
            assert (diff <= bound).all(), f"episode {e} {k}: ours {ours[k][e]}, LeRobot's {theirs[k]}, bound {bound}"
            checked += 1
    assert checked == 4 * len(QUANTILE_KEYS)


def test_row_groups_hold_whole_episodes_of_about_4096_frames():
    from kaoffline.data.writer import row_groups

    sizes = row_groups([50] * 200)
    assert sum(sizes) == 10_000 and all(s % 50 == 0 for s in sizes)
    assert all(s >= 4096 for s in sizes[:-1]) and all(s < 4096 + 50 for s in sizes)
    assert row_groups([30, 5000, 20]) == [5030, 20] and row_groups([]) == []
