import numpy as np
import pytest

import kaoffline.data.lerobot_io as lio
import kaoffline.data.writer as writer
from conftest import load_lerobot
from kaoffline.data import LeRobotWriter, collect_features, read_frames


def _episodes(n, start=0, t=50):
    rng = np.random.default_rng(start)
    feats = collect_features(25)
    eps = [{k: (rng.random((t, *v["shape"])) > 0.5 if v["dtype"] == "bool" else rng.random((t, *v["shape"])).astype(np.float32))
            for k, v in feats.items()} for _ in range(n)]
    for ep in eps:   # the sparse reward the reader checks for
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

    feats = {**collect_features(25), **lio.DEFAULT_FEATURES}
    assert lio.arrow_schema(feats).equals(get_hf_features_from_features(feats).arrow_schema, check_metadata=True)
    theirs = create_empty_dataset_info("v3.0", 25, lio._json_features(feats), use_videos=False).to_dict()
    assert lio.empty_info(feats) == theirs
    rng = np.random.default_rng(0)
    rows = [lio.episode_stats(rng.random((1, t, 4)))for t in (50, 20, 7)]
    rows = [{k: v[0] for k, v in r.items()} for r in rows]
    ours, ref = lio._aggregate_feature(rows), aggregate_feature_stats(rows)
    assert ours.keys() == ref.keys()
    for k in ref:
        np.testing.assert_allclose(ours[k], ref[k], rtol=1e-12, err_msg=k)


def test_row_groups_hold_whole_episodes_of_about_4096_frames():
    from kaoffline.data.lerobot_io import row_groups

    sizes = row_groups([50] * 200)
    assert sum(sizes) == 10_000 and all(s % 50 == 0 for s in sizes)
    assert all(s >= 4096 for s in sizes[:-1]) and all(s < 4096 + 50 for s in sizes)
    assert row_groups([30, 5000, 20]) == [5030, 20] and row_groups([]) == []
