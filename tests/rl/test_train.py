import csv
import json

import numpy as np
import pytest
import torch
from conftest import ka, load_lerobot, tiny_dataset, tree_bytes

from kaoffline.policies.trained import read_policy
from kaoffline.rl import PolicyTrainConfig, Trainer, train_policy


def tiny(out, **kw):
    base = dict(env_id="FetchReach-v4", out=str(out), epochs=1, cycles=2, batches=3, test_episodes=2, seed=3)
    return PolicyTrainConfig(**{**base, **kw})


def test_checkpoint_gives_the_same_actions(tmp_path):
    t = Trainer(tiny(tmp_path / "run"))
    t.run_epoch()
    t.save()
    rng = np.random.default_rng(0)
    o, g = rng.normal(size=(64, 10)).astype(np.float32), rng.normal(size=(64, 3)).astype(np.float32)
    with torch.no_grad():
        expected = t.agent.actor(t.agent.inputs(o, g)).numpy()
    np.testing.assert_allclose(read_policy(tmp_path / "run/checkpoints/last").actions(o, g), expected, atol=1e-5)
    np.testing.assert_allclose(
        read_policy(tmp_path / "run", "FetchReach-v4").actions(o, g), expected, atol=1e-5
    )  # best
    t2 = Trainer(tiny(tmp_path / "run"))
    t2.restore(tmp_path / "run/checkpoints/last")
    with torch.no_grad():
        np.testing.assert_array_equal(t2.agent.actor(t2.agent.inputs(o, g)).numpy(), expected)
        x = t.agent.inputs(o, g)
        np.testing.assert_array_equal(
            t2.agent.critic(x, t2.agent.actor(x)).numpy(), t.agent.critic(x, t.agent.actor(x)).numpy()
        )
    assert t2.replay.size == t.replay.size and t2.epoch == 1


def test_resume_continues_the_epoch_count(tmp_path):
    run = tmp_path / "run"
    first = train_policy(tiny(run, epochs=1))
    assert first["epochs"] == 1 and first["resumed_from_epoch"] == 0
    second = train_policy(tiny(run, epochs=3))
    assert second["resumed_from_epoch"] == 1 and [h["epoch"] for h in second["history"]] == [1, 2, 3]
    rows = list(csv.DictReader((run / "progress.csv").open()))
    assert [r["epoch"] for r in rows] == ["1", "2", "3"]
    for col in (
        "test_success_rate",
        "train_success_rate",
        "mean_q",
        "actor_loss",
        "critic_loss",
        "env_steps",
        "wall_time_s",
    ):
        assert col in rows[0]
    assert int(rows[2]["env_steps"]) == 3 * (2 * 2 * 50 + 2 * 50)  # cycles x 2 episodes + test episodes
    assert second["replay_episodes"] == 3 * 2 * 2
    assert (run / "curves.png").stat().st_size > 1000
    with pytest.raises(Exception, match="seed"):
        train_policy(tiny(run, epochs=4, seed=4))


def test_record_writes_training_rollouts_as_a_dataset(tmp_path):
    summary = train_policy(tiny(tmp_path / "run", record=str(tmp_path / "rec"), workers=2))
    ds = load_lerobot(tmp_path / "rec")
    assert ds.num_episodes == summary["replay_episodes"] == 2 * 2 * 2  # workers x cycles x 2
    prov = json.loads((tmp_path / "rec/meta/kaoffline.json").read_text())
    assert prov["env_id"] == "FetchReach-v4"


def test_offline_mode_trains_from_a_dataset_without_stepping_the_env(tmp_path):
    ka(
        "collect",
        "--env",
        "FetchReach-v4",
        "--policy",
        "random",
        "--episodes",
        "6",
        "--out",
        tmp_path / "d",
        "--seed",
        "1",
    )
    summary = train_policy(tiny(tmp_path / "run", mode="offline", datasets=[str(tmp_path / "d")]))
    h = summary["history"][-1]
    assert h["env_steps"] == 2 * 50  # the test episodes only
    assert summary["replay_episodes"] == 6 and np.isfinite(h["critic_loss"])


def test_cli_train_and_eval(tmp_path):
    r = ka(
        "train",
        "policy",
        "--env",
        "FetchReach-v4",
        "--out",
        tmp_path / "run",
        "--epochs",
        "1",
        "--cycles",
        "2",
        "--no-progress",
    )
    assert "best test success" in r.stdout
    ka(
        "eval",
        "--policy",
        tmp_path / "run",
        "--env",
        "FetchReach-v4",
        "--episodes",
        "30",
        "--out",
        tmp_path / "ev",
        "--no-progress",
        "--record",
        tmp_path / "evrec",
    )
    ev = json.loads((tmp_path / "ev/eval.json").read_text())
    assert ev["n_episodes"] == 30 and 0 <= ev["ci95"][0] <= ev["success_rate"] <= ev["ci95"][1] <= 1
    assert sum(z["n_episodes"] for z in ev["zones"].values()) == 30
    for png in ("dot_maps.png", "failure_distance.png"):
        assert (tmp_path / "ev" / png).stat().st_size > 1000
    assert load_lerobot(tmp_path / "evrec").num_episodes == 30
    assert "run directory" in ka("info", tmp_path / "run").stdout
    assert "30 episodes: success" in ka("info", tmp_path / "ev").stdout
    # a second evaluation replaces the folder as a whole (no file of the first left over) ...
    (tmp_path / "ev" / "stale.txt").write_text("from before")
    ka(
        "eval",
        "--policy",
        tmp_path / "run",
        "--env",
        "FetchReach-v4",
        "--episodes",
        "10",
        "--out",
        tmp_path / "ev",
        "--no-progress",
    )
    assert json.loads((tmp_path / "ev/eval.json").read_text())["n_episodes"] == 10
    assert sorted(p.name for p in (tmp_path / "ev").iterdir()) == [
        "dot_maps.png",
        "episodes.npz",
        "eval.json",
        "failure_distance.png",
    ]
    # ... so an --out holding anything else is refused, untouched
    before = tree_bytes(tmp_path / "run")
    r = ka(
        "eval",
        "--policy",
        tmp_path / "run",
        "--env",
        "FetchReach-v4",
        "--episodes",
        "5",
        "--out",
        tmp_path / "run",
        "--no-progress",
        check=False,
    )
    assert r.returncode == 2 and "not a `ka eval` output" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert tree_bytes(tmp_path / "run") == before


# -- bad inputs ---------------------------------------------------------------------------------
def train_cli(tmp_path, *extra):
    return ka(
        "train",
        "policy",
        "--out",
        tmp_path / "run",
        "--epochs",
        "1",
        "--cycles",
        "1",
        "--no-progress",
        *extra,
        check=False,
    )


def one_line_error(r, *needles):
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    for n in needles:
        assert n in lines[0], lines[0]


def test_dataset_of_another_env(tmp_path):
    tiny_dataset(tmp_path / "d", env_id="FetchSlide-v4")
    one_line_error(
        train_cli(tmp_path, "--env", "FetchPush-v4", "--dataset", tmp_path / "d"), "kaoffline.json", "FetchSlide-v4"
    )
    assert not (tmp_path / "run").exists()  # refused before the run directory is made


def test_dataset_of_another_observation_size(tmp_path):
    tiny_dataset(tmp_path / "d", obs_dim=25, env_id="FetchReach-v4")
    one_line_error(
        train_cli(tmp_path, "--env", "FetchReach-v4", "--dataset", tmp_path / "d"), "observation.state", "25"
    )


def test_ca_with_final_her_needs_annotation_columns(tmp_path):
    tiny_dataset(tmp_path / "d")
    r = train_cli(
        tmp_path,
        "--env",
        "FetchPush-v4",
        "--dataset",
        tmp_path / "d",
        "--ca",
        "ca1",
        "--her",
        "final",
        "--mode",
        "offline",
    )
    one_line_error(r, "annotation.orig.reward", "ka annotate")


def test_predictor_of_another_env(tmp_path):
    from kaoffline.predictor.model import PredictorConfig, RewardPredictor, save_predictor

    save_predictor(RewardPredictor(PredictorConfig(obs_dim=25, horizon=5, env_id="FetchSlide-v4")), tmp_path / "pred")
    r = train_cli(tmp_path, "--env", "FetchPush-v4", "--ca", "ca1", "--predictor", tmp_path / "pred")
    one_line_error(r, "config.json", "FetchSlide-v4")
    r = train_cli(tmp_path, "--env", "FetchReach-v4", "--ca", "ca1", "--predictor", tmp_path / "pred")
    one_line_error(r, "config.json", "obs_dim")


def test_online_ca_needs_a_predictor(tmp_path):
    one_line_error(train_cli(tmp_path, "--env", "FetchPush-v4", "--ca", "ca1"), "--predictor")


@pytest.mark.slow
def test_fetch_reach_learns(tmp_path):
    summary = train_policy(PolicyTrainConfig(env_id="FetchReach-v4", out=str(tmp_path / "run"), epochs=5, seed=0))
    assert summary["best_test_success_rate"] >= 0.9
    from kaoffline.evaluate import evaluate_policy

    assert (
        evaluate_policy(str(tmp_path / "run"), "FetchReach-v4", str(tmp_path / "ev"), episodes=200)["success_rate"]
        >= 0.9
    )


def test_auto_precision_is_resolved_and_recorded(tmp_path):
    from kaoffline.rl.config import native_bf16

    train_policy(tiny(tmp_path / "run"))
    saved = json.loads((tmp_path / "run/config.json").read_text())
    assert saved["precision"] == ("bf16" if native_bf16() else "fp32")
    second = train_policy(tiny(tmp_path / "run", epochs=2))  # auto again: the same run continues
    assert second["resumed_from_epoch"] == 1


def test_resume_compares_paths_by_the_files_they_name(tmp_path, monkeypatch):
    from dataclasses import asdict

    from kaoffline.rl.config import TrainError
    from kaoffline.rl.rundir import check_resumable

    monkeypatch.chdir(tmp_path)
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps(asdict(tiny(run, ca="ca1", predictor="runs/p", datasets=["data/d"]))))
    # the same files spelled another way: the same run
    check_resumable(run, tiny(run, ca="ca1", predictor="./runs/p/", datasets=[str(tmp_path / "data" / "d")]), False)
    with pytest.raises(TrainError, match=r"config.json: this run directory holds a run with predictor=\"runs/p\""):
        check_resumable(run, tiny(run, ca="ca1", predictor="runs/q", datasets=["data/d"]), False)
    with pytest.raises(TrainError, match="datasets"):
        check_resumable(run, tiny(run, ca="ca1", predictor="runs/p", datasets=["data/d", "data/e"]), False)


def test_bf16_trains_a_fetch_reach_epoch_without_native_bf16(tmp_path, monkeypatch):
    """--precision bf16 in software (what a CPU without AMX / AVX512-BF16 runs): it trains, records
    bf16, continues, and its weights are not the fp32 run's (the rounding is applied)."""
    from kaoffline.cpu import BF16_ENV

    monkeypatch.setenv(BF16_ENV, "software")
    train_policy(tiny(tmp_path / "bf16", precision="bf16"))
    train_policy(tiny(tmp_path / "fp32", precision="fp32"))
    assert json.loads((tmp_path / "bf16/config.json").read_text())["precision"] == "bf16"
    bf16, fp32 = (read_policy(tmp_path / f"{p}/checkpoints/last") for p in ("bf16", "fp32"))
    assert all(np.isfinite(w).all() for w in bf16.weights)
    assert not all(np.array_equal(a, b) for a, b in zip(bf16.weights, fp32.weights))
    assert train_policy(tiny(tmp_path / "bf16", precision="bf16", epochs=2))["resumed_from_epoch"] == 1


def test_polyak_and_target_clip_reach_the_agent(tmp_path):
    """--polyak / --no-clip-return reach the update: one cycle of one update at polyak 0.5 leaves
    each target parameter halfway between its old value and the main net's, worked out on copies."""
    tiny_dataset(tmp_path / "d", obs_dim=10, env_id="FetchReach-v4")
    data = [str(tmp_path / "d")]
    t = Trainer(
        tiny(tmp_path / "run", mode="offline", datasets=data, cycles=1, batches=1, polyak=0.5, clip_return=False)
    )
    assert t.agent.cfg.polyak == 0.5 and t.agent.cfg.clip_return is False
    t.load_datasets()
    target0 = [p.detach().clone() for p in t.agent.critic_target.parameters()]
    seen = {}
    update_targets = t.agent.update_targets

    def spy():
        seen["main"] = [p.detach().clone() for p in t.agent.critic.parameters()]
        update_targets()

    t.agent.update_targets = spy
    t.run_epoch()
    for p, p0, m in zip(t.agent.critic_target.parameters(), target0, seen["main"]):
        assert (m - p0).abs().max() > 1e-6  # the update moved the main net
        torch.testing.assert_close(p.detach(), 0.5 * p0 + 0.5 * m, rtol=1e-6, atol=1e-7)
    t.close()


def test_polyak_is_a_resume_key_and_needs_a_critic(tmp_path):
    from dataclasses import asdict

    from kaoffline.rl.config import TrainError
    from kaoffline.rl.rundir import check_resumable

    run = tmp_path / "run"
    run.mkdir()
    saved = asdict(tiny(run))
    del saved["polyak"], saved["clip_return"]  # a run made before the settings existed: 0.95, clipped
    (run / "config.json").write_text(json.dumps(saved))
    check_resumable(run, tiny(run), False)
    with pytest.raises(TrainError, match="polyak"):
        check_resumable(run, tiny(run, polyak=0.995), False)
    with pytest.raises(TrainError, match="clip_return"):
        check_resumable(run, tiny(run, clip_return=False), False)
    tiny_dataset(tmp_path / "d", obs_dim=10, env_id="FetchReach-v4")
    common = ("--env", "FetchReach-v4", "--mode", "offline", "--objective", "gcsl", "--dataset", tmp_path / "d")
    one_line_error(train_cli(tmp_path, *common, "--polyak", "0.9"), "--polyak 0.9", "no critic")
    one_line_error(train_cli(tmp_path, *common, "--no-clip-return"), "--no-clip-return", "no critic")
    assert not (tmp_path / "run" / "progress.csv").exists()
