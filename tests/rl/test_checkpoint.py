"""Checkpoints that resume exactly and cannot execute code; the reference's replay capacity,
initialisation and best-policy rule."""

import csv
import json
import math
import pickle

import numpy as np
import pytest
import torch
from conftest import ka

from kaoffline.rl import PolicyTrainConfig, Trainer, train_policy
from kaoffline.rl.checkpoint import CheckpointError


def tiny(out, **kw):
    base = dict(env_id="FetchReach-v4", out=str(out), epochs=1, cycles=2, batches=2, test_episodes=2, seed=3)
    return PolicyTrainConfig(**{**base, **kw})


def test_replay_capacity_is_buffer_size_per_worker():
    t = Trainer(tiny("/nonexistent", workers=4, buffer_size=5_000, rollout_procs=1))
    assert t.replay.max_episodes == 4 * 5_000 // 50  # the reference: one buffer of buffer_size in each of 4 processes


def test_xavier_uniform_weights_and_zero_biases():
    from kaoffline.rl.ddpg import DDPG, DDPGConfig

    agent = DDPG(DDPGConfig(obs_dim=25), seed=0)
    for net in (agent.actor, agent.critic):
        for lin in (m for m in net.modules() if isinstance(m, torch.nn.Linear)):
            fan_out, fan_in = lin.weight.shape
            bound = math.sqrt(6.0 / (fan_in + fan_out))  # Glorot & Bengio (2010), eq. 16
            w = lin.weight.detach().numpy()
            assert np.abs(w).max() <= bound and np.abs(w).max() > 0.95 * bound
            # U(-a, a) has variance a^2 / 3; 4 standard errors of the sample variance
            se = bound**2 * math.sqrt(4 / 45 / w.size)
            assert abs(w.var() - bound**2 / 3) < 4 * se
            assert not lin.bias.detach().numpy().any()
    # torch's default (kaiming_uniform(a=sqrt(5))) would give bound 1/sqrt(fan_in): 0.0625 for 256 inputs, Xavier 0.108
    assert np.abs(agent.actor.net[2].weight.detach().numpy()).max() > 0.1


def test_best_policy_is_the_last_epoch_with_the_top_score(tmp_path):
    # baselines her/experiment/train.py: `if success_rate >= best_success_rate`: a tie goes to the later epoch
    t = Trainer(tiny(tmp_path / "run"))
    for score in (0.25, 0.5, 0.5, 0.25):
        t.run_epoch()
        t.history[-1]["test_success_rate"] = score
        t.save()
    assert json.loads((tmp_path / "run/checkpoints/best/config.json").read_text())["epoch"] == 3
    assert json.loads((tmp_path / "run/checkpoints/last/config.json").read_text())["epoch"] == 4


def _replay_arrays(t):
    return {k: v.copy() for k, v in t.replay.episodes().items() if k not in ("r_orig", "r_final")}


def test_resume_restores_the_replay_and_the_rng_bit_for_bit(tmp_path):
    cfg = tiny(tmp_path / "run", epochs=3, buffer_size=250)  # 5 episodes: the ring overwrites from epoch 2
    t = Trainer(cfg)
    for _ in range(2):
        t.run_epoch()
        t.save()
    t.replay.data["future_keys"][1, 7] = 11  # a worked-out key survives the checkpoint
    t.save()
    t2 = Trainer(tiny(tmp_path / "run", epochs=3, buffer_size=250))
    t2.restore(tmp_path / "run/checkpoints/last")
    assert (
        (t2.replay.size, t2.replay.next, t2.replay.stored)
        == (t.replay.size, t.replay.next, t.replay.stored)
        == (5, 3, 8)
    )
    for k, v in _replay_arrays(t).items():
        np.testing.assert_array_equal(_replay_arrays(t2)[k], v, err_msg=k)
    assert t2.rng.random() == t.rng.random()
    # only the chunks still holding held episodes are kept: serials 3..7 of 8 stored
    chunks = sorted(p.name for p in (tmp_path / "run/checkpoints/replay").glob("*.npz"))
    assert all(int(n.split("-")[1].split(".")[0]) > 3 for n in chunks)
    # epoch 3 from the restored trainer equals epoch 3 of the original, bit for bit
    a, b = t.run_epoch(), t2.run_epoch()
    assert {k: v for k, v in a.items() if k != "wall_time_s"} == {k: v for k, v in b.items() if k != "wall_time_s"}


def _chunk_names(run):
    return sorted(tuple(int(x) for x in p.stem.split("-")) for p in (run / "checkpoints/replay").glob("*.npz"))


def test_chunks_of_an_uncommitted_epoch_or_an_earlier_attempt_are_never_read(tmp_path):
    from kaoffline.rl.checkpoint import save_replay_chunk

    run = tmp_path / "run"
    t = Trainer(tiny(run, epochs=3))
    t.run_epoch()
    t.save()
    stored = t.replay.stored
    # an epoch that wrote its chunk and was killed before `last`: more episodes than a real epoch stores
    t.replay.store({k: np.full_like(t.replay.data[k][:9], 7.0) for k in ("o", "ag", "g", "u")})
    save_replay_chunk(run / "checkpoints/replay", t.replay, 0, [])  # (0, stored + 9): overlaps everything
    t2 = Trainer(tiny(run, epochs=3))
    t2.restore(run / "checkpoints/last")
    assert t2.replay.stored == stored and not (t2.replay.data["o"][:stored] == 7.0).any()
    for _ in range(2):
        t2.run_epoch()
        t2.save()
    names = _chunk_names(run)
    assert all(b <= c for (_, b), (c, _) in zip(names, names[1:]))  # disjoint: the leftover is gone
    t3 = Trainer(tiny(run, epochs=3))
    t3.restore(run / "checkpoints/last")
    for k, v in _replay_arrays(t2).items():
        np.testing.assert_array_equal(_replay_arrays(t3)[k], v, err_msg=k)


def test_a_fresh_start_drops_what_an_attempt_killed_before_its_first_checkpoint_left(tmp_path):
    from kaoffline.rl.checkpoint import save_replay_chunk

    run = tmp_path / "run"
    t = Trainer(tiny(run, cycles=3))
    t.run_epoch()
    save_replay_chunk(run / "checkpoints/replay", t.replay, 0, [])  # then killed: no `last`
    train_policy(tiny(run, epochs=2))  # another run in the same --out
    assert _chunk_names(run) == [(0, 4), (4, 8)]  # 2 cycles x 2 episodes an epoch


def test_a_pickled_checkpoint_is_never_loaded(tmp_path):
    run = tmp_path / "run"
    train_policy(tiny(run))
    last = run / "checkpoints/last"
    for name in ("trainer.json", "trainer.safetensors"):
        (last / name).unlink()
    marker = tmp_path / "pwned"

    class Payload:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    (last / "trainer.pt").write_bytes(pickle.dumps({"epoch": Payload()}))
    r = ka(
        "train",
        "policy",
        "--env",
        "FetchReach-v4",
        "--out",
        run,
        "--epochs",
        "2",
        "--cycles",
        "2",
        "--no-progress",
        "--seed",
        "3",
        check=False,
    )
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "pickle" in r.stderr, r.stderr
    assert not marker.exists()


@pytest.mark.parametrize("damage", ["arrays", "tree", "chunk"])
def test_a_damaged_checkpoint_is_one_line(tmp_path, damage):
    run = tmp_path / "run"
    train_policy(tiny(run))
    last = run / "checkpoints/last"
    named = last
    if damage == "arrays":
        p = last / "trainer.safetensors"
        p.write_bytes(p.read_bytes()[:100])
    elif damage == "tree":
        (last / "trainer.json").write_text(json.dumps({"dict": [["agent", {"exec": "os.system('x')"}]]}))
    else:  # a replay chunk cut short: the file is named, not the checkpoint that lists it
        named = sorted((run / "checkpoints/replay").glob("*.npz"))[0]
        named.write_bytes(named.read_bytes()[:100])
    with pytest.raises(CheckpointError) as e:
        train_policy(tiny(run, epochs=2))
    assert "\n" not in str(e.value) and str(named) in str(e.value)
    if damage == "chunk":
        assert str(e.value).startswith(f"{named}: not a readable .npz of plain arrays (")


def test_an_object_array_in_a_replay_chunk_is_named_and_never_unpickled(tmp_path):
    run = tmp_path / "run"
    train_policy(tiny(run))
    chunk = sorted((run / "checkpoints/replay").glob("*.npz"))[0]
    with np.load(chunk) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["g"] = np.array([{"exec": "x"}] * len(arrays["g"]), dtype=object)
    np.savez(chunk, **arrays)
    with pytest.raises(CheckpointError) as e:
        train_policy(tiny(run, epochs=2))
    assert str(e.value) == f"{chunk}: replay array 'g' is an object array (it would need unpickling), expected float32"


def test_annotated_dataset_must_match_the_runs_credit_settings(tmp_path):
    ka(
        "collect",
        "--env",
        "FetchReach-v4",
        "--policy",
        "random",
        "--episodes",
        "4",
        "--out",
        tmp_path / "d",
        "--seed",
        "1",
    )
    ka("train", "predictor", "--dataset", tmp_path / "d", "--out", tmp_path / "p", "--epochs", "1", "--no-progress")
    ka(
        "train",
        "predictor",
        "--dataset",
        tmp_path / "d",
        "--out",
        tmp_path / "p2",
        "--epochs",
        "1",
        "--seed",
        "1",
        "--no-progress",
    )
    ka(
        "annotate",
        "--dataset",
        tmp_path / "d",
        "--predictor",
        tmp_path / "p",
        "--strategy",
        "ca1",
        "--out",
        tmp_path / "a",
    )
    base = [
        "train",
        "policy",
        "--env",
        "FetchReach-v4",
        "--dataset",
        tmp_path / "a",
        "--ca",
        "ca1",
        "--her",
        "final",
        "--epochs",
        "1",
        "--cycles",
        "1",
        "--no-progress",
    ]
    cases = [
        (["--predictor", tmp_path / "p", "--distribution-length", "3"], "distribution_length is 5"),
        (["--predictor", tmp_path / "p", "--min-nominations", "3"], "min_nominations is 2"),
        (["--predictor", tmp_path / "p2"], "another predictor"),
        (["--predictor", tmp_path / "p", "--ca", "ca2"], 'annotation.strategy is "ca1"'),
    ]
    for i, (extra, says) in enumerate(cases):
        r = ka(*base, "--out", tmp_path / f"run{i}", *extra, check=False)
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and says in r.stderr, r.stderr
        assert "kaoffline.json" in r.stderr
    ka(*base, "--out", tmp_path / "ok", "--predictor", tmp_path / "p")  # the matching settings train


def test_resume_repairs_progress_and_keeps_the_runs_thread_count(tmp_path):
    run = tmp_path / "run"
    train_policy(tiny(run, epochs=2, learner_threads=2))
    lines = (run / "progress.csv").read_text().splitlines()
    (run / "progress.csv").write_text("\n".join(lines[:-1]) + "\n")  # killed after `last`, before progress.csv
    summary = train_policy(tiny(run, epochs=2))  # auto threads: continues with the run's 2
    assert summary["resumed_from_epoch"] == 2
    assert [r["epoch"] for r in csv.DictReader((run / "progress.csv").open())] == ["1", "2"]
    assert json.loads((run / "config.json").read_text())["learner_threads"] == 2
    with pytest.raises(Exception, match="learner_threads"):
        train_policy(tiny(run, epochs=3, learner_threads=1))


def test_each_epoch_records_the_rollout_processes_it_ran_with(tmp_path):
    from kaoffline.reproduce.report import cpu_seconds
    from kaoffline.reproduce.runs import progress_rows

    run = tmp_path / "run"
    train_policy(tiny(run, workers=2, rollout_procs=1))
    summary = train_policy(tiny(run, workers=2, epochs=2, rollout_procs=2))  # continued on 2 processes
    assert summary["resumed_from_epoch"] == 1
    rows = progress_rows(run)
    assert [r["rollout_procs"] for r in rows] == [1.0, 2.0]
    # epoch 1 on one CPU, epoch 2 on two
    wall1, wall2 = rows[0]["wall_time_s"], rows[1]["wall_time_s"]
    assert cpu_seconds(rows, first_cpus=1) == (pytest.approx(wall1 + 2 * (wall2 - wall1)), 2, True)
