"""Offline experiments on `ka reproduce`: a [datasets.*] recipe collected once, annotated once per
credit method, trained from by each objective, and reported against the data's own success."""

import json
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from reproduce_helpers import ka_reproduce, kill_ray_processes, write_spec

from kaoffline.reproduce.spec import SpecError, is_builtin_policy, load_spec, parse_spec, plan_runs, select

ROOT = Path(__file__).resolve().parents[2]

OFFLINE_SPEC = """
[defaults]
her = "final"
distribution_length = 5
offset_length = "auto"
min_nominations = 2
epochs = 1
eval_episodes = 6
cycles = 1
batches = 2
test_episodes = 1
precision = "fp32"
mode = "offline"
env = "FetchReach-v4"
zone = "all"
workers = 1
seeds = [0]
dataset = "reach-random"
predictor = "tiny"

[predictors.tiny]
datasets = [{ policy = "random", episodes = 6, seed = 1 }]
train = { epochs = 1, lr = 1e-3, seed = 0 }

[datasets.reach-random]
policy = "random"
episodes = 8
seed = 5

[experiments.td3bc]
objective = "td3bc"
methods = ["none", "ca1"]

[experiments.gcsl]
objective = "gcsl"
methods = ["none"]
"""


def _spec(text: str, tmp_path: Path) -> dict:
    return parse_spec(text, str(tmp_path / "offline.toml"))


def test_offline_runs_share_one_dataset_and_one_annotated_copy(tmp_path):
    spec = _spec(OFFLINE_SPEC + '\n[experiments.ddpg]\nobjective = "ddpg"\nmethods = ["ca1"]\n', tmp_path)
    runs = {r.id: r for r in plan_runs(spec, tmp_path / "out")}
    none, ca1, gcsl, ddpg = runs["td3bc/none-s0"], runs["td3bc/ca1-s0"], runs["gcsl/none-s0"], runs["ddpg/ca1-s0"]
    key = none.dataset["key"]
    raw = tmp_path / "out" / "datasets" / key / key
    # none trains from the collected dataset, ca1 from its annotated copy; every objective the same ones
    assert none.train["datasets"] == gcsl.train["datasets"] == [str(raw)]
    assert ca1.train["datasets"] == ddpg.train["datasets"] == [ca1.dataset["annotation"]["dir"]]
    assert Path(ca1.dataset["annotation"]["dir"]).parent == raw.parent
    assert (none.train["mode"], none.train["objective"], gcsl.train["objective"]) == ("offline", "td3bc", "gcsl")
    assert ca1.dataset["annotation"]["predictor_key"] == ca1.predictor_key != None  # noqa: E711
    assert none.dataset["annotation"] is None and none.predictor_key is None
    # another credit setting is another annotated copy of the same collection
    other = _spec(OFFLINE_SPEC.replace("distribution_length = 5", "distribution_length = 3"), tmp_path)
    ca1_d3 = next(r for r in plan_runs(other, tmp_path / "out") if r.id == "td3bc/ca1-s0")
    assert ca1_d3.dataset["key"] == key and ca1_d3.dataset["annotation"]["dir"] != ca1.dataset["annotation"]["dir"]
    # another recipe is another collection
    seed6 = _spec(OFFLINE_SPEC.replace("seed = 5", "seed = 6"), tmp_path)
    assert plan_runs(seed6, tmp_path / "out")[0].dataset["key"] != key


def test_a_zoo_policy_is_found_relative_to_the_spec(tmp_path):
    spec = load_spec(ROOT / "experiments" / "offline.toml")
    runs = plan_runs(select(spec, "offline.toml", None, None, None), tmp_path)
    policies = {r.dataset["policy"] for r in runs if not is_builtin_policy(r.dataset["recipe"]["policy"])}
    assert policies == {str(ROOT / "policies" / n) for n in ("fetchpush-ca1-200ep", "fetchslide-all-none-s1-bf16")}


@pytest.mark.parametrize(
    "change, words",
    [
        (('dataset = "reach-random"\n', ""), ["[td3bc] dataset: missing", 'mode = "offline"']),
        (('mode = "offline"\n', ""), ["[td3bc] dataset: 'reach-random'", "only an offline experiment"]),
        (('dataset = "reach-random"', 'dataset = "nope"'), ["unknown dataset 'nope'", "reach-random"]),
        (('policy = "random"\nepisodes = 8', 'policy = "policies/none"\nepisodes = 8'), ["no such policy folder"]),
        (('objective = "td3bc"', 'objective = "bc"'), ["[td3bc] objective: bc: expected one of ddpg, td3bc"]),
        (("episodes = 8", "episodes = 0"), ["[datasets.reach-random] episodes"]),
    ],
)
def test_bad_offline_specs_are_one_line(tmp_path, change, words):
    with pytest.raises(SpecError) as e:
        _spec(OFFLINE_SPEC.replace(*change), tmp_path)
    message = str(e.value)
    assert "\n" not in message and "offline.toml" in message
    for w in words:
        assert w in message, message


@pytest.mark.timeout(900)
def test_tiny_offline_grid_collects_annotates_trains_and_reports_against_the_data(tmp_path):
    from kaoffline.data.reader import frames_fingerprint
    from kaoffline.reproduce.export import export_grid, finished_policies

    ray_dir = tempfile.mkdtemp(prefix="kr", dir="/tmp")
    try:
        spec, out = write_spec(tmp_path, OFFLINE_SPEC, "offline.toml"), tmp_path / "out"
        r = ka_reproduce(ray_dir, spec, "--out", out, "--no-progress", timeout=800)
        assert r.returncode == 0, r.stdout + r.stderr
        # exported as records, then a new machine: nothing is collected, annotated or trained again,
        # and the report still has the data's own success (the recipe is in the records)
        export_grid(out, tmp_path / "records")
        again = write_spec(tmp_path, 'records = "records"\n' + OFFLINE_SPEC, "again.toml")
        r2 = ka_reproduce(ray_dir, again, "--out", tmp_path / "new-machine", "--no-progress", timeout=300)
    finally:
        kill_ray_processes(ray_dir)
        shutil.rmtree(ray_dir, ignore_errors=True)
    assert r2.returncode == 0 and r2.stdout.startswith("nothing to do: all 3 selected runs are finished"), r2.stdout
    assert sorted(p.name for p in (tmp_path / "new-machine").iterdir()) == ["report", "spec.json"]
    # an offline run's zoo name says so (it never takes the name of an online run of the same method)
    assert sorted(name for _, name in finished_policies(out)) == [
        "fetchreach-all-ca1-s0-fp32-offline-td3bc",
        "fetchreach-all-none-s0-fp32-offline-gcsl",
        "fetchreach-all-none-s0-fp32-offline-td3bc",
    ]
    runs = {x.id: x for x in plan_runs(load_spec(spec), out)}
    raw = Path(runs["td3bc/none-s0"].dataset["raw"])
    # the data's own success, read here from the parquet files themselves
    table = pq.read_table(sorted((raw / "data").rglob("*.parquet")), columns=["episode_index", "next.success"])
    ep = table["episode_index"].to_numpy()
    success = np.asarray(table["next.success"].to_pylist(), bool).reshape(len(ep), -1)[:, 0]
    last = np.r_[ep[1:] != ep[:-1], True]
    recipe = json.loads((raw.parent / "recipe.json").read_text())
    assert recipe["episodes_collected"] == len(np.unique(ep)) == 8
    assert recipe["success_last_step"] == int(success[last].sum())
    assert recipe["frames_sha256"] == frames_fingerprint(raw)  # a rebuild elsewhere is checked by it
    # the annotated copy is ka annotate's, with the run's strategy and predictor
    ann = Path(runs["td3bc/ca1-s0"].dataset["annotation"]["dir"])
    meta = json.loads((ann / "meta" / "kaoffline.json").read_text())
    assert meta["annotation"]["strategy"] == "ca1"
    for run_id in ("td3bc/none-s0", "td3bc/ca1-s0", "gcsl/none-s0"):
        config = json.loads((Path(runs[run_id].dir) / "config.json").read_text())
        assert config["mode"] == "offline" and config["datasets"] == runs[run_id].train["datasets"]
        assert (Path(runs[run_id].dir) / "eval-last" / "eval.json").is_file()
    k = recipe["success_last_step"]
    for report in (out / "report", tmp_path / "new-machine" / "report"):
        md = (report / "report.md").read_text()
        assert f"The data's own success: {100 * k / 8:.1f}% [" in md and "of 8 episodes" in md
        assert "| ca1 - none |" in md and "offline td3bc" in md and "offline gcsl" in md


def test_an_offline_comparison_sets_the_last_policies_side_by_side(tmp_path):
    """compare_with on an offline experiment pairs the last policies (the offline number), not the best."""
    from reproduce_helpers import GOALS, fake_run

    from kaoffline.data.atomic import write_json_atomic
    from kaoffline.evaluate.core import success_summary
    from kaoffline.reproduce.report import write_report

    text = OFFLINE_SPEC.replace("eval_episodes = 6", "eval_episodes = 40") + (
        '\n[experiments.td3bc-no-l2]\nobjective = "td3bc"\naction_l2 = 0.0\nmethods = ["none"]\ncompare_with = "td3bc"\n'
    )
    spec = _spec(text, tmp_path)
    runs = {r.id: r for r in plan_runs(spec, tmp_path / "out")}
    best = np.arange(40) < 30  # both runs' best policies alike: a best-policy comparison would read +0.0
    for run_id, last_k in (("td3bc/none-s0", 20), ("td3bc-no-l2/none-s0", 24)):
        fake_run(runs[run_id], 1, best)
        last = np.arange(40) < last_k
        out = Path(runs[run_id].dir) / "eval-last"
        distance = np.where(last, 0.01, 0.3)
        write_json_atomic(
            out / "eval.json", {"env_id": "FetchReach-v4", "zone": "all", **success_summary(last, GOALS, distance)}
        )
        np.savez(out / "episodes.npz", goal=GOALS, success=last, final_distance=distance)
    md = (write_report(spec, list(runs.values()), tmp_path / "out", "s.toml") / "report.md").read_text()
    # the setting td3bc leaves out reads as the trainer's default (1.0), not "default"
    assert "Beside [td3bc]: the same runs (method, seed, goals) with action_l2 0.0 (td3bc: 1.0)" in md
    assert "Last policies' success, and the difference paired by goal." in md
    # last policies: 24 of 40 against 20 of 40 on the same goals, 4 discordant, all for td3bc-no-l2: +10.0 points
    assert "| none | 60.0 | 50.0 | 1 | 40 | +10.0 [" in md


def test_a_rebuilt_dataset_is_compared_with_its_record_by_the_frames_digest(tmp_path):
    from kaoffline.reproduce.datasets import frames_against_record

    ds = {"raw": str(tmp_path / "out/datasets/k1/k1"), "key": "k1"}
    mine, record = tmp_path / "out/datasets/k1/recipe.json", tmp_path / "records/datasets/k1/recipe.json"
    for f in (mine, record):
        f.parent.mkdir(parents=True)
    mine.write_text(json.dumps({"frames_sha256": "ab"}))
    assert frames_against_record(ds, str(tmp_path / "records")) is None  # no record of it
    record.write_text(json.dumps({"success_rate": 0.2}))
    assert frames_against_record(ds, str(tmp_path / "records")) is None  # a record from before the digest
    record.write_text(json.dumps({"frames_sha256": "ab"}))
    assert frames_against_record(ds, str(tmp_path / "records")) is True
    record.write_text(json.dumps({"frames_sha256": "cd"}))
    assert frames_against_record(ds, str(tmp_path / "records")) is False
    assert frames_against_record(ds, None) is None
