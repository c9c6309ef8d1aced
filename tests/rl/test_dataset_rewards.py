"""The credited rewards of an annotated dataset reach the trainer's minibatch, `ka train policy
--mode offline --her final --ca ca1 --dataset datasets/sample-push-ca1`: a kept-goal row gets
`annotation.orig.reward`, a row relabelled with the episode's final achieved goal gets
`annotation.final.reward`. The expected values are read from the dataset's parquet files with
pyarrow, and each minibatch row is located by its (state, action), not by the sampler's indices."""

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from kaoffline.rl import PolicyTrainConfig, Trainer

DATA = Path(__file__).resolve().parents[2] / "datasets" / "sample-push-ca1"
T = 50
THRESHOLD = 0.05  # FetchPush's distance threshold (the dataset's meta/kaoffline.json says the same)


def parquet_episodes() -> dict[str, np.ndarray]:
    """The dataset's columns as (E, T, ...) float32 arrays, straight from its parquet files."""
    files = sorted((DATA / "data").glob("chunk-*/*.parquet"))
    assert files, f"no parquet files under {DATA / 'data'}"
    table = pa.concat_tables([pq.read_table(f) for f in files])
    ep_idx = table.column("episode_index").to_numpy()
    frame = table.column("frame_index").to_numpy()
    order = np.lexsort((frame, ep_idx))
    n_ep = len(np.unique(ep_idx))
    assert len(order) == n_ep * T and (frame[order].reshape(n_ep, T) == np.arange(T)).all()
    out = {}
    for key in (
        "observation.state",
        "observation.desired_goal",
        "action",
        "next.observation.state",
        "next.observation.achieved_goal",
        "annotation.orig.reward",
        "annotation.final.reward",
    ):
        col = table.column(key).combine_chunks()
        if pa.types.is_fixed_size_list(col.type):
            values = col.flatten().to_numpy().reshape(len(col), col.type.list_size)
        else:
            values = col.to_numpy()
        out[key] = np.asarray(values, np.float32)[order].reshape(n_ep, T, *values.shape[1:])
    return out


@pytest.fixture(scope="module")
def data():
    return parquet_episodes()


@pytest.fixture(scope="module")
def trainer(tmp_path_factory, data):
    # what `ka train policy --env FetchPush-v4 --mode offline --her final --ca ca1 --dataset DATA` builds
    cfg = PolicyTrainConfig(
        env_id="FetchPush-v4",
        out=str(tmp_path_factory.mktemp("ca1") / "run"),
        mode="offline",
        her="final",
        ca="ca1",
        datasets=[str(DATA)],
        seed=5,
        cycles=1,
        batches=3,
        batch_size=256,
        episodes_per_worker=1,
        test_episodes=1,
        rollout_procs=1,
    )
    t = Trainer(cfg)
    try:
        t.load_datasets()
        yield t
    finally:
        t.close()


def locate(batch: dict, data: dict) -> tuple[np.ndarray, np.ndarray]:
    """(episode, t) of every minibatch row, found by its state and action in the dataset."""
    where = {}
    states, actions = data["observation.state"], data["action"]
    for e in range(states.shape[0]):
        for t in range(T):
            key = states[e, t].tobytes() + actions[e, t].tobytes()
            assert key not in where, "two dataset rows share a state and an action: cannot locate rows"
            where[key] = (e, t)
    found = [
        where.get(np.asarray(o, np.float32).tobytes() + np.asarray(u, np.float32).tobytes())
        for o, u in zip(batch["o"], batch["u"])
    ]
    assert None not in found, "a minibatch row's (state, action) is no row of the dataset"
    ep, t = np.array(found).T
    return ep, t


def expected_rewards(batch: dict, data: dict):
    """(credited r, HER r, relabelled) of a minibatch, from the dataset's columns."""
    ep, t = locate(batch, data)
    np.testing.assert_array_equal(batch["o2"], data["next.observation.state"][ep, t])
    final_ag = data["next.observation.achieved_goal"][:, -1]  # (E, 3) the episode's last achieved goal
    desired = data["observation.desired_goal"][ep, t]
    is_final = (batch["g"] == final_ag[ep]).all(axis=1)
    is_desired = (batch["g"] == desired).all(axis=1)
    # the drawn episodes must tell the two goals apart, else a row's variant is unknowable
    assert not (is_final & is_desired).any(), "an episode whose final achieved goal is its desired goal"
    assert (is_final | is_desired).all(), "a goal that is neither the episode goal nor its final achieved goal"
    relabelled = is_final
    r = np.where(relabelled, data["annotation.final.reward"][ep, t], data["annotation.orig.reward"][ep, t])
    d = np.sqrt(((data["next.observation.achieved_goal"][ep, t].astype(np.float64) - batch["g"]) ** 2).sum(axis=1))
    assert (np.abs(d - THRESHOLD) > 1e-6).all(), "a distance on the threshold: float32 rounding could flip its reward"
    r_her = np.where(d <= THRESHOLD, 0.0, -1.0)
    return r, r_her, relabelled, ep, t


def test_the_minibatch_holds_the_annotated_rewards_of_each_goal_variant(trainer, data):
    batch = trainer.sample()
    r, r_her, relabelled, ep, t = expected_rewards(batch, data)
    np.testing.assert_array_equal(batch["relabelled"], relabelled)
    ro, rf = data["annotation.orig.reward"][ep, t], data["annotation.final.reward"][ep, t]
    # a swap of the two columns (or HER's rewards in their place) must show: the minibatch has rows of
    # each variant whose two annotated rewards differ, and rows whose credited reward is not HER's
    assert (relabelled & (ro != rf)).sum() >= 5 and (~relabelled & (ro != rf)).sum() >= 5
    assert (r != r_her).sum() >= 5
    np.testing.assert_array_equal(batch["r_her"], r_her)
    np.testing.assert_array_equal(batch["r"], r)


def test_credited_share_is_the_share_of_rewards_credit_changed(trainer, data, monkeypatch):
    drawn = []
    sample = trainer.sample

    def recording_sample():
        batch = sample()
        drawn.append({k: np.array(v, copy=True) for k, v in batch.items()})
        return batch

    monkeypatch.setattr(trainer, "sample", recording_sample)
    row = trainer.run_epoch()
    assert len(drawn) == 3
    shares = []
    for batch in drawn:
        r, r_her, *_ = expected_rewards(batch, data)
        np.testing.assert_array_equal(batch["r"], r)
        shares.append(np.mean(r != r_her))
    assert 0 < np.mean(shares) < 1
    assert row["credited_share"] == pytest.approx(np.mean(shares), rel=1e-12, abs=0)
