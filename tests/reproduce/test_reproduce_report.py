"""The report from run directories written by hand (the trainer's progress.csv writer, the
evaluator's eval.json summary): numbers, partial runs, zones, budget, figures."""

import json
import shutil

import numpy as np
import pandas as pd
import pytest
from reproduce_helpers import fake_run, near_far

from kaoffline.data.atomic import write_json_atomic
from kaoffline.reproduce.report import mean_std, moving_average, write_report
from kaoffline.reproduce.runs import run_state
from kaoffline.reproduce.spec import parse_spec, plan_runs

SPEC = """
[predictors.p]
datasets = [{ policy = "random", episodes = 4, seed = 0 }]
train = { epochs = 1, lr = 1e-3, seed = 0 }

[experiments.slide]
env = "FetchSlide-v4"
zone = "all"
workers = 4
her = "final"
methods = ["none", "ca1"]
distribution_length = 5
offset_length = "auto"
min_nominations = 2
epochs = 8
seeds = [0, 1]
eval_episodes = 40
predictor = "p"
paper = { none = [61.37, 1.29], ca1 = [68.77, 1.34] }
"""


def test_report_of_finished_and_partial_runs(tmp_path):
    spec = parse_spec(SPEC, "s.toml")
    runs = {r.id: r for r in plan_runs(spec, tmp_path)}
    fake_run(runs["slide/none-s0"], 8, near_far(16, 4))  # 50% (near 80%, far 20%)
    fake_run(runs["slide/none-s1"], 8, near_far(12, 8))  # 50%
    fake_run(runs["slide/ca1-s0"], 8, near_far(20, 10))  # 75%
    fake_run(runs["slide/ca1-s1"], 5, None)  # interrupted at epoch 5 of 8
    assert run_state(runs["slide/ca1-s1"]).label == "epoch 5/8" and run_state(runs["slide/none-s0"]).finished
    # an evaluation of fewer epochs than the run has is stale: the run is not finished
    write_json_atomic(tmp_path / "slide" / "ca1-s0" / "eval-last" / "evaluated.json", {"epochs_trained": 7})
    assert run_state(runs["slide/ca1-s0"]).label == "trained, evaluation pending"
    write_json_atomic(tmp_path / "slide" / "ca1-s0" / "eval-last" / "evaluated.json", {"epochs_trained": 8})

    report = write_report(spec, list(runs.values()), tmp_path, "s.toml")
    results = pd.read_csv(report / "results.csv")
    assert list(results.method) == ["none", "ca1"]
    none, ca1 = results.iloc[0], results.iloc[1]
    assert (none.best_mean, none.best_std, none.best_n, none.paper_mean) == (50.0, 0.0, 2, 61.37)
    assert (ca1.best_mean, ca1.best_n, ca1.unfinished) == (75.0, 1, "s1: epoch 5/8")
    assert none.last_mean == 0.0

    md = (report / "report.md").read_text()
    assert (
        "| none | 61.37 +- 1.29 | 50.00 +- 0.00 (n=2) | 0.00 +- 0.00 | 8 epochs x 4 workers, 2 seeds, 40 eval episodes, auto |"
        in md
    )
    assert "| ca1 | 68.77 +- 1.34 | 75.00 (n=1) (s1: epoch 5/8) |" in md
    # per zone: near 80 and 60 -> 70 +- 14.1 (sample std: sqrt((10^2 + 10^2) / 1)); pooled 28 of 40
    assert "| none | 70.0 +- 14.1 (n=2); pooled 70.0 [" in md and "] of 40 | 30.0 +- 14.1 (n=2); pooled 30.0 [" in md
    assert "2-epoch moving average" in md  # 8 epochs: a quarter of them
    # the guideline: with none and ca1 only "ca1 > none" near the arm is testable, on seed 0 alone
    # (ca1-s1 is unfinished). Near pairs: ca1 20 of 20, none 16 of 20, all 4 discordant for ca1:
    # +20 points, half width 1.959964 x sqrt(4 - 20 x 0.2^2) / 20 = 17.53
    assert "| near | ca1 > none | 1 | 20 | +20.0 [+2.5, +37.5] | +20.0 | holds |" in md
    assert "far | ca2" not in md and "zone >" not in md

    table = pd.read_csv(report / "runs.csv")
    partial = table[table.run == "slide/ca1-s1"].iloc[0]
    assert (partial.epochs_done, partial.finished, partial.wall_time_s, partial.cpus) == (5, False, 10.0, 2)
    assert np.isclose(table.cpu_hours.sum(), (3 * 16 + 10) * 2 / 3600)
    assert "CPU-hours" in md and "Planning the whole grid" in md
    for name in ("curves.png", "dot-maps-none.png", "failure-distance-none.png", "dot-maps-ca1.png"):
        assert (report / "slide" / name).stat().st_size > 1000, name
    # a second build replaces the first whole
    (report / "stale.txt").write_text("x")
    assert not (write_report(spec, list(runs.values()), tmp_path, "s.toml") / "stale.txt").exists()
    assert not list(tmp_path.glob(".report*"))
    assert json.loads(json.dumps(results.to_dict()))  # plain values


def test_the_guideline_table_says_holds_reversed_not_separated_and_waiting(tmp_path):
    from kaoffline.reproduce.report import best_outcomes, guideline_table

    spec = parse_spec(SPEC.replace('methods = ["none", "ca1"]', 'methods = ["none", "ca1", "ca2", "zone"]'), "s.toml")
    runs = {r.id: r for r in plan_runs(spec, tmp_path)}
    fake_run(runs["slide/none-s0"], 8, near_far(18, 2))
    fake_run(runs["slide/ca1-s0"], 8, near_far(17, 3))
    fake_run(runs["slide/ca2-s0"], 8, near_far(8, 16))
    finished = {"slide/none-s0", "slide/ca1-s0", "slide/ca2-s0"}
    rows = {
        line.split(" | ")[1]: line
        for line in guideline_table(best_outcomes(list(runs.values()), finished, "slide"), spec, "slide").splitlines()[
            2:
        ]
    }
    # near, ca1 against ca2: 9 discordant pairs for ca1, none against it: +45 points
    assert rows["ca1 > ca2"].startswith("| near | ca1 > ca2 | 1 | 20 | +45.0 [") and rows["ca1 > ca2"].endswith(
        "| holds |"
    )
    # near, ca1 17 against none 18 (ca1's successes are a subset of none's): -5 [-14.6, +4.6]
    assert rows["ca1 > none"] == "| near | ca1 > none | 1 | 20 | -5.0 [-14.6, +4.6] | -5.0 | not separated |"
    assert rows["ca2 > ca1"].startswith("| far | ca2 > ca1 | 1 | 20 | +65.0 [") and rows["ca2 > ca1"].endswith(
        "| holds |"
    )
    # the zone-adaptive run has not finished: its claims wait
    assert rows["zone > none"] == "| all | zone > none | 0 | 0 | - | - | waiting for both runs |"
    # a claim the other way round reads "reversed": ca2's near success against ca1's
    fake_run(runs["slide/zone-s0"], 8, near_far(8, 3))
    finished.add("slide/zone-s0")
    rows = {
        line.split(" | ")[1]: line
        for line in guideline_table(best_outcomes(list(runs.values()), finished, "slide"), spec, "slide").splitlines()[
            2:
        ]
    }
    assert rows["zone > none"].endswith("| reversed |") and rows["zone > ca2"].endswith("| reversed |")
    # FetchPush has no zones: the near claims on all 40 goals, no far claims
    push = parse_spec(SPEC.replace('env = "FetchSlide-v4"', 'env = "FetchPush-v4"'), "s.toml")
    table = guideline_table(best_outcomes(list(plan_runs(push, tmp_path)), finished, "slide"), push, "slide")
    assert "| all (EDAR, as near) | ca1 > none | 1 | 40 | +0.0 [" in table and "ca2 > ca1" not in table
    # far-zone FetchSlide has no near goals: its table holds the far claims only
    far = parse_spec(
        SPEC.replace('zone = "all"', 'zone = "far"').replace(
            'methods = ["none", "ca1"]', 'methods = ["none", "ca1", "ca2"]'
        ),
        "s.toml",
    )
    table = guideline_table({}, far, "slide")
    assert [line.split(" | ")[:2] for line in table.splitlines()[2:]] == [
        ["| far", "ca2 > ca1"],
        ["| far", "ca2 > none"],
    ]


def test_the_plan_weighs_each_run_by_its_own_cpus():
    from kaoffline.reproduce.report import budget_section

    spec = parse_spec(SPEC, "s.toml")  # slide: 2 methods x 2 seeds, 8 epochs
    spec["experiments"]["slide"]["epochs"] = 200
    runs = pd.DataFrame(
        [
            {
                "run": "slide/none-s0",
                "experiment": "slide",
                "epochs": 200,
                "epochs_done": 100,
                "wall_time_s": 36000.0,
                "cpus": 2,
                "cpu_hours": 20.0,
                "cpus_recorded": True,
                "precision": "bf16",
            },
            {
                "run": "slide/ca1-s0",
                "experiment": "slide",
                "epochs": 200,
                "epochs_done": 50,
                "wall_time_s": 9000.0,
                "cpus": 1,
                "cpu_hours": 2.5,
                "cpus_recorded": True,
                "precision": "bf16",
            },
        ]
    )
    # s / epoch 360 and 180: mean 270, 15.0 h a run; CPU-s / epoch 720 and 180: mean 450,
    # x 200 epochs x 4 runs / 3600 = 100.0 CPU-hours (not 270 x 2 CPUs x 800 / 3600 = 120)
    assert "| slide | 270.0 | 4 | 1-2 | 100.0 | 15.0 |" in budget_section(runs, spec)


def test_cpu_hours_sum_each_epochs_wall_time_times_its_cpus(tmp_path):
    from kaoffline.reproduce.report import budget_section, cpu_seconds, gather

    # cumulative wall 10, 20, 30, 45 s on 2, 2, 1, 1 CPUs: 10 x 2 + 10 x 2 + 10 x 1 + 15 x 1 = 65
    rows = [{"wall_time_s": w, "rollout_procs": p} for w, p in ((10, 2), (20, 2), (30, 1), (45, 1))]
    assert cpu_seconds(rows, first_cpus=4) == (65.0, 1, True)
    # a progress.csv from before the column: every epoch on the first invocation's CPUs, 45 x 4
    assert cpu_seconds([{"wall_time_s": w} for w in (10, 20, 30, 45)], first_cpus=4) == (180.0, 4, False)
    assert cpu_seconds([], first_cpus=3) == (0.0, 3, True)

    spec = parse_spec(SPEC, "s.toml")
    runs = {r.id: r for r in plan_runs(spec, tmp_path)}
    fake_run(runs["slide/none-s0"], 4, None, wall_per_epoch=10.0, procs=[2, 2, 1, 1])  # 10 x (2 + 2 + 1 + 1) = 60
    fake_run(runs["slide/ca1-s0"], 4, None, wall_per_epoch=10.0)  # config.json's 2: 80
    table = gather([runs["slide/none-s0"], runs["slide/ca1-s0"]]).set_index("run")
    assert table.loc["slide/none-s0", "cpu_hours"] == pytest.approx(60 / 3600)
    assert table.loc["slide/none-s0", "cpus"] == 1 and table.loc["slide/ca1-s0", "cpus"] == 2
    assert table.loc["slide/ca1-s0", "cpu_hours"] == pytest.approx(80 / 3600)
    text = budget_section(table.reset_index(), spec)
    assert "1 of the runs (slide/ca1-s0) trained before progress.csv recorded each epoch's CPUs" in text
    only_old = budget_section(table.reset_index().iloc[1:], spec)
    assert "All of these runs trained before progress.csv recorded each epoch's CPUs" in only_old
    assert "trained before" not in budget_section(table.reset_index().iloc[:1], spec)
    # planning: CPU-s / epoch 15 and 20, mean 17.5 x 8 epochs x 4 runs / 3600 = 0.16 CPU-hours
    assert "| slide | 10.0 | 4 | 1-2 | 0.2 | 0.0 |" in text


def test_moving_average_matches_its_definition():
    x = np.array([0, 1, 1, 0, 1.0])
    np.testing.assert_allclose(moving_average(x, 2), [0, 0.5, 1, 0.5, 0.5])
    np.testing.assert_allclose(moving_average(x, 50), np.cumsum(x) / np.arange(1, 6))


def test_mean_and_sample_std_over_seeds():
    mean, std, n = mean_std(pd.Series([40.0, 60.0, np.nan]))  # an unfinished seed is left out
    assert (mean, n) == (50.0, 2) and abs(std - 14.142135623730951) < 1e-12  # sqrt(((-10)^2 + 10^2) / (2 - 1))
    mean, std, n = mean_std(pd.Series([70.0]))
    assert (mean, n) == (70.0, 1) and np.isnan(std)


def test_a_budget_below_what_a_run_trained_is_refused(tmp_path):
    import pytest

    from kaoffline.reproduce.runs import check_resumable
    from kaoffline.reproduce.spec import SpecError

    runs = {r.id: r for r in plan_runs(parse_spec(SPEC, "s.toml"), tmp_path)}
    fake_run(runs["slide/none-s0"], 8, None)
    check_resumable(runs["slide/none-s0"])  # 8 of 8: fine
    short = {r.id: r for r in plan_runs(parse_spec(SPEC.replace("epochs = 8", "epochs = 5"), "s.toml"), tmp_path)}
    with pytest.raises(SpecError, match="trained 8 epochs, more than the 5 asked"):
        check_resumable(short["slide/none-s0"])


def test_a_run_not_started_counts_the_cpus_its_spec_asks_for(tmp_path):
    from kaoffline.reproduce.report import gather

    # 4 workers: one CPU each without trial_cpus; trial_cpus = 1 asks for one in all
    for text, cpus in ((SPEC, 4), (SPEC.replace("workers = 4", "workers = 4\ntrial_cpus = 1"), 1)):
        runs = list(plan_runs(parse_spec(text, "s.toml"), tmp_path / str(cpus)))
        table = gather(runs)
        assert set(table.cpus) == {cpus} and set(table.cpu_hours) == {0.0}
    # once trained, the count its config.json records (the CPUs Tune gave its first invocation)
    fake_run(runs[0], 2, None)
    assert gather(runs[:1]).cpus.iloc[0] == 2


def test_the_paper_order_table_pairs_every_method_the_paper_ranks(tmp_path):
    from kaoffline.reproduce.report import best_outcomes, paper_order_table

    spec = parse_spec(SPEC.replace('methods = ["none", "ca1"]', 'methods = ["none", "ca1", "ca2"]'), "s.toml")
    runs = {r.id: r for r in plan_runs(spec, tmp_path)}
    fake_run(runs["slide/none-s0"], 8, near_far(18, 2))
    fake_run(runs["slide/ca1-s0"], 8, near_far(17, 3))
    finished = {"slide/none-s0", "slide/ca1-s0"}
    table = paper_order_table(best_outcomes(list(runs.values()), finished, "slide"), spec, "slide")
    # the paper ranks ca1 (68.77) above none (61.37); ca2 has no paper number, so no row.
    # Ours on all 40 goals: one discordant pair each way (goal 17 for none, goal 22 for ca1):
    # +0 points, half width 1.959964 x sqrt(2) / 40 = 6.93
    assert table.splitlines()[2:] == ["| ca1 > none | +7.40 | 1 | 40 | +0.0 [-6.9, +6.9] | +0.0 | not separated |"]
    # ca1 losing 6 goals none wins and winning none: the paper's order reversed, -15 points
    shutil.rmtree(runs["slide/ca1-s0"].dir)
    fake_run(runs["slide/ca1-s0"], 8, near_far(12, 2))
    row = paper_order_table(best_outcomes(list(runs.values()), finished, "slide"), spec, "slide").splitlines()[2]
    assert row.startswith("| ca1 > none | +7.40 | 1 | 40 | -15.0 [") and row.endswith("| reversed |")


def test_one_h_mm_ss_for_the_report_and_the_live_view():
    from kaoffline.reproduce.progress import _duration
    from kaoffline.reproduce.report import hms

    assert hms(3725.4) == "1:02:05" == _duration(3725.4) and hms(59.6) == "0:01:00"
    assert _duration(12.34) == "12.3 s" and _duration(float("nan")) == "-"


def test_per_seed_differences_say_how_many_seeds_share_the_pooled_sign():
    from kaoffline.reproduce.report import per_seed_signs

    assert per_seed_signs([29.3, 68.2], 48.8) == "+29.3, +68.2 (2 of 2 seeds of its sign)"
    assert per_seed_signs([-2.2, 0.5, 0.0], -1.4) == "-2.2, +0.5, +0.0 (1 of 3 seeds of its sign)"
    assert per_seed_signs([3.0], 3.0) == "+3.0"  # one seed: nothing to agree with
