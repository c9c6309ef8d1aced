"""Committed records (the spec's `records`): which count as finished, which are refused, what the
report makes of records without per-episode outcomes, the export, the paper's own records and the
order a fresh grid on them starts in. Hand-written run directories; no Ray."""

import json
import math
import shutil
from pathlib import Path

import pandas as pd
import pytest
from reproduce_helpers import TINY_SPEC, fake_run, near_far

from kaoffline.reproduce.export import export_grid
from kaoffline.reproduce.report import unpaired_difference, write_report
from kaoffline.reproduce.runs import check_record, results_dir, run_state
from kaoffline.reproduce.spec import SpecError, check_same_grid, load_spec, parse_spec, plan_runs, select

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "experiments" / "paper.toml"

SPEC = """
records = "rec"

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
precision = "bf16"
"""


def _plan(tmp_path, text=SPEC):
    spec = parse_spec(text, str(tmp_path / "s.toml"))
    return spec, {r.id: r for r in plan_runs(spec, tmp_path / "out")}


def _old_machine(run) -> dict:
    """The paths a record's config.json holds: of the machine that trained it."""
    key = run.predictor_key
    return {"out": f"/old/grid/{run.id}", "predictor": f"/old/grid/predictors/{key}/predictor" if key else None}


def _wilson(k, n, z=1.959964):
    p = k / n
    centre, half = (
        (p + z * z / (2 * n)) / (1 + z * z / n),
        z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n),
    )
    return centre - half, centre + half


def test_unpaired_difference_is_newcombes_method_10():
    # Newcombe (1998), Statistics in Medicine 17:873, Table II, method 10: 56/70 - 48/80 and 9/10 - 3/10
    d, lo, hi = unpaired_difference(56, 70, 48, 80)
    assert (round(d, 4), round(lo, 4), round(hi, 4)) == (0.2, 0.0524, 0.3339)
    d, lo, hi = unpaired_difference(9, 10, 3, 10)
    assert (round(d, 4), round(lo, 4), round(hi, 4)) == (0.6, 0.1705, 0.8090)
    assert all(math.isnan(x) for x in unpaired_difference(1, 0, 1, 5))


def test_a_finished_record_counts_and_a_partial_one_restarts(tmp_path):
    spec, runs = _plan(tmp_path)
    none0, ca10, ca11 = runs["slide/none-s0"], runs["slide/ca1-s0"], runs["slide/ca1-s1"]
    # records made on another machine: its paths in config.json; the predictor by its folder name
    fake_run(none0, 8, near_far(16, 4), where=none0.record, episodes=False, config=_old_machine(none0))
    fake_run(ca10, 8, near_far(20, 10), where=ca10.record, episodes=False, config=_old_machine(ca10))
    fake_run(ca11, 5, None, where=ca11.record, config=_old_machine(ca11))  # in flight when its machine went
    for r in runs.values():
        check_record(r)
    assert run_state(none0).finished and run_state(none0).source == "record"
    assert results_dir(ca10) == Path(ca10.record)
    state = run_state(ca11)
    assert not state.finished and state.epochs_done == 0 and state.record_epochs == 5
    assert state.label == "not started; its record stopped at 5/8, restarts at 0"
    assert results_dir(ca11) == Path(ca11.dir)
    # a run directory that holds a run is the run, whatever its record says
    fake_run(none0, 3, None)
    assert run_state(none0).label == "epoch 3/8" and run_state(none0).source == "run"


@pytest.mark.parametrize(
    "setting, words",
    [
        ({"batch_size": 128}, "was trained with batch_size=128, the spec asks for batch_size=256"),  # a trainer default
        ({"precision": "fp32"}, 'precision="fp32", the spec asks for precision="bf16"'),
        (
            {"predictor": "/old/grid/predictors/0123456789abcdef/predictor"},
            'predictor="0123456789abcdef", the spec asks for predictor="',
        ),
        ({"seed": 1}, "seed=1, the spec asks for seed=0"),
    ],
)
def test_a_record_of_another_setting_is_refused_with_one_line(tmp_path, setting, words):
    spec, runs = _plan(tmp_path)
    r = runs["slide/ca1-s0"]
    fake_run(r, 8, near_far(20, 10), where=r.record, config={**_old_machine(r), **setting})
    with pytest.raises(SpecError) as e:
        check_record(r)
    message = str(e.value)
    assert "\n" not in message and message.startswith(f"{r.record}/config.json: the record of slide/ca1-s0 ")
    assert words in message and "not mixed into this grid" in message, message


def test_a_record_of_other_goals_or_a_longer_budget_is_refused(tmp_path):
    spec, runs = _plan(tmp_path)
    r = runs["slide/none-s0"]
    fake_run(r, 8, near_far(20, 10), where=r.record, config=_old_machine(r))
    ev = Path(r.record) / "eval-best" / "eval.json"
    ev.write_text(json.dumps({**json.loads(ev.read_text()), "n_episodes": 1000}))
    with pytest.raises(
        SpecError,
        match=r"eval-best/eval.json: the record of slide/none-s0 was evaluated with n_episodes=1000, the spec asks for 40",
    ):
        check_record(r)
    # with the spec's precision left to `auto`, a record keeps what its machine chose
    _, auto = _plan(tmp_path / "auto", SPEC.replace('precision = "bf16"\n', ""))
    a = auto["slide/none-s0"]
    fake_run(a, 10, None, where=a.record, config={**_old_machine(a), "precision": "bf16"})
    with pytest.raises(SpecError, match="has trained 10 epochs, more than the 8 asked"):
        check_record(a)


def test_records_without_episodes_are_compared_unpaired_and_said_so(tmp_path):
    spec, runs = _plan(tmp_path)
    # seed 0: records exported before episodes.npz was; seed 1: trained here, with episodes
    for run, success in (("slide/none-s0", near_far(16, 4)), ("slide/ca1-s0", near_far(20, 10))):
        fake_run(runs[run], 8, success, where=runs[run].record, episodes=False, config=_old_machine(runs[run]))
    fake_run(runs["slide/none-s1"], 8, near_far(12, 8))
    fake_run(runs["slide/ca1-s1"], 8, near_far(14, 8))
    md = (write_report(spec, list(runs.values()), tmp_path / "out", "s.toml") / "report.md").read_text()
    assert "2 of the finished runs are read from the records in" in md
    assert (
        "2 of these records hold no per-episode outcomes (exported before episodes.npz was): slide/none-s0, slide/ca1-s0"
        in md
    )
    # near, ca1 > none: paired on seed 1 (14 against 12 of 20, both succeed on the first 12: 2 discordant
    # pairs for ca1: +10 points, half width 1.959964 x sqrt(2 - 20 x 0.1^2) / 20 = 13.1 points)
    assert "| near | ca1 > none | 1 | 20 | +10.0 [-3.1, +23.1] | +10.0 | not separated |" in md
    # and unpaired on both seeds: 20 + 14 of 40 near goals against 16 + 12 of 40 (Newcombe, from the Wilson intervals)
    (la, ha), (lb, hb) = _wilson(34, 40), _wilson(28, 40)
    d = 34 / 40 - 28 / 40
    lo, hi = (
        d - math.sqrt((34 / 40 - la) ** 2 + (hb - 28 / 40) ** 2),
        d + math.sqrt((ha - 34 / 40) ** 2 + (28 / 40 - lb) ** 2),
    )
    row = (
        f"| near | ca1 > none | 2 | not paired (s0: episodes not exported); 40 + 40 unpaired | "
        f"{100 * d:+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}] unpaired | +20.0, +10.0 (2 of 2 seeds of its sign) | not separated (unpaired) |"
    )
    assert row in md, md
    assert "Rows marked unpaired compare runs whose records hold no per-episode outcomes" in md
    # the dot maps of seed 1, the lowest seed with episodes; seed 0 said to have none
    assert (
        "ca1: ![dot-maps-ca1.png](slide/dot-maps-ca1.png) ![failure-distance-ca1.png](slide/failure-distance-ca1.png); "
        "s0 without per-episode outcomes" in md
    )
    assert (tmp_path / "out" / "report" / "slide" / "dot-maps-ca1.png").stat().st_size > 1000
    # the tables read the records as local runs: 50% (near 80%, far 20%) and 75%
    results = pd.read_csv(tmp_path / "out" / "report" / "results.csv").set_index("method")
    assert results.loc["none", "best_mean"] == 50.0 and results.loc["ca1", "best_mean"] == (75.0 + 55.0) / 2
    assert results.loc["ca1", "precision"] == "bf16"


def test_only_records_without_episodes_give_unpaired_rows_and_no_dot_maps(tmp_path):
    spec, runs = _plan(tmp_path, SPEC.replace("seeds = [0, 1]", "seeds = [0]"))
    for run, success in (("slide/none-s0", near_far(16, 4)), ("slide/ca1-s0", near_far(20, 10))):
        fake_run(runs[run], 8, success, where=runs[run].record, episodes=False, config=_old_machine(runs[run]))
    md = (write_report(spec, list(runs.values()), tmp_path / "out", "s.toml") / "report.md").read_text()
    # near: 20 of 20 against 16 of 20, from the eval.json zones; the Wilson interval of 20/20 is [0.839, 1]
    (la, ha), (lb, hb) = _wilson(20, 20), _wilson(16, 20)
    lo, hi = 0.2 - math.sqrt((1 - la) ** 2 + (hb - 0.8) ** 2), 0.2 + math.sqrt((ha - 1) ** 2 + (0.8 - lb) ** 2)
    assert (
        f"| near | ca1 > none | 1 | not paired (s0: episodes not exported); 20 + 20 unpaired | "
        f"+20.0 [{100 * lo:+.1f}, {100 * hi:+.1f}] unpaired | +20.0 | "
    ) in md, md
    assert "none: no dot maps: s0 without per-episode outcomes (episodes not exported)" in md
    assert not list((tmp_path / "out" / "report" / "slide").glob("dot-maps-*"))


def test_an_experiment_is_shown_beside_the_one_it_repeats(tmp_path):
    text = (
        SPEC.replace("seeds = [0, 1]", "seeds = [0]")
        + """
[experiments.slide-fp32]
env = "FetchSlide-v4"
zone = "all"
workers = 4
her = "final"
methods = ["ca1"]
distribution_length = 5
offset_length = "auto"
min_nominations = 2
epochs = 8
seeds = [0]
eval_episodes = 40
predictor = "p"
precision = "fp32"
priority = 1
compare_with = "slide"
"""
    )
    spec, runs = _plan(tmp_path, text)
    assert list(runs)[-1] == "slide-fp32/ca1-s0"
    fake_run(runs["slide/ca1-s0"], 8, near_far(20, 10))
    md = (write_report(spec, list(runs.values()), tmp_path / "out", "s.toml") / "report.md").read_text()
    assert 'Beside [slide]: the same runs (method, seed, goals) with precision "fp32" (slide: "bf16").' in md
    assert "| ca1 | - | 75.0 | 0 | 0 | - | - | waiting for both runs |" in md
    fake_run(runs["slide-fp32/ca1-s0"], 8, near_far(18, 12))
    md = (write_report(spec, list(runs.values()), tmp_path / "out", "s.toml") / "report.md").read_text()
    # paired: fp32 loses near goals 18, 19 and wins far goals 10, 11: 4 discordant, +0 [-9.8, +9.8]
    # (1.959964 x sqrt(4) / 40 = 9.8 points)
    assert "| ca1 | 75.0 | 75.0 | 1 | 40 | +0.0 [-9.8, +9.8] | +0.0 | not separated |" in md
    assert "| slide-fp32/ca1-s0 | 8/8 |" in md and "| fp32 |" in md
    # the goals must be the same ones: another episode count is refused in the spec
    with pytest.raises(SpecError, match=r"\[slide-fp32\] compare_with: \[slide\] has eval_episodes 40, this one 41"):
        parse_spec(
            text.replace(
                'eval_episodes = 40\npredictor = "p"\nprecision = "fp32"',
                'eval_episodes = 41\npredictor = "p"\nprecision = "fp32"',
            ),
            "s.toml",
        )


def test_pinning_a_precision_left_to_auto_keeps_the_grid_but_changing_it_does_not():
    auto = parse_spec(TINY_SPEC.replace('precision = "fp32"\n', ""), "a.toml")
    check_same_grid(
        auto, parse_spec(TINY_SPEC, "b.toml"), "out/spec.json", "b.toml"
    )  # auto -> fp32: the runs are checked one by one
    with pytest.raises(SpecError, match=r'\[reach\] training.precision is "fp32" there, "bf16" in b.toml'):
        check_same_grid(
            parse_spec(TINY_SPEC, "a.toml"),
            parse_spec(TINY_SPEC.replace('"fp32"', '"bf16"'), "b.toml"),
            "out/spec.json",
            "b.toml",
        )


def test_the_export_keeps_records_the_grid_lacks_and_adds_the_episodes(tmp_path, capsys):
    spec, runs = _plan(tmp_path)
    grid = tmp_path / "out"
    # the grid: seed 1 trained here; its report built
    fake_run(runs["slide/none-s1"], 8, near_far(12, 8))
    fake_run(runs["slide/ca1-s1"], 3, None)
    (grid / "spec.json").write_text(json.dumps({"spec": "s.toml", "experiments": spec["experiments"]}))
    write_report(spec, list(runs.values()), grid, "s.toml")
    (grid / "slide" / "none-s1" / "checkpoints").mkdir()
    (grid / "slide" / "none-s1" / "checkpoints" / "big.bin").write_bytes(b"x" * 100)
    key = runs["slide/ca1-s1"].predictor_key
    (grid / "predictors" / key / "predictor").mkdir(parents=True)
    (grid / "predictors" / key / "predictor" / "model.safetensors").write_bytes(b"w")
    (grid / "predictors" / key / "recipe.json").write_text("{}")
    # the records: seed 0 from a machine that is gone, a stale seed-1 record, another study's results
    rec = Path(spec["records"])
    fake_run(runs["slide/none-s0"], 8, near_far(16, 4), where=runs["slide/none-s0"].record, episodes=False)
    fake_run(runs["slide/ca1-s1"], 7, None, where=runs["slide/ca1-s1"].record)
    (rec / "key_actions").mkdir()
    (rec / "key_actions" / "k.md").write_text("mine")
    before_s0 = {p.name: p.read_bytes() for p in Path(runs["slide/none-s0"].record).rglob("*") if p.is_file()}

    summary = export_grid(grid, rec)
    assert summary == {"runs": ["slide/ca1-s1", "slide/none-s1"], "kept": ["slide/none-s0"], "predictors": [key]}
    assert {p.name: p.read_bytes() for p in Path(runs["slide/none-s0"].record).rglob("*") if p.is_file()} == before_s0
    got = sorted(
        str(p.relative_to(rec / "runs" / "slide" / "none-s1"))
        for p in (rec / "runs" / "slide" / "none-s1").rglob("*")
        if p.is_file()
    )
    assert got == [
        "config.json",
        "eval-best/episodes.npz",
        "eval-best/eval.json",
        "eval-best/evaluated.json",
        "eval-last/episodes.npz",
        "eval-last/eval.json",
        "eval-last/evaluated.json",
        "progress.csv",
    ]
    # the grid's partial seed-1 run replaces the stale record of it (3 epochs, not 7)
    assert len((rec / "runs" / "slide" / "ca1-s1" / "progress.csv").read_text().splitlines()) == 1 + 3
    assert (rec / "key_actions" / "k.md").read_text() == "mine"
    assert (rec / "report" / "report.md").read_bytes() == (grid / "report" / "report.md").read_bytes()
    assert (rec / "predictors" / key / "predictor" / "model.safetensors").read_bytes() == b"w"
    assert not list(rec.glob(".*"))
    # the zoo's list: finished and evaluated runs with a best checkpoint (ca1-s1 is at epoch 3 of 8)
    from kaoffline.reproduce.export import main

    (grid / "slide" / "none-s1" / "checkpoints" / "best").mkdir()
    (grid / "slide" / "none-s1" / "checkpoints" / "best" / "config.json").write_text("{}")
    assert main(["--out", str(grid), "--policies"]) == 0
    assert capsys.readouterr().out == f"{grid / 'slide' / 'none-s1'} fetchslide-all-none-s1-bf16\n"
    # what it exported is read back as the grid's runs were: the finished one from its record
    shutil.rmtree(grid)
    assert run_state(runs["slide/none-s1"]).source == "record" and run_state(runs["slide/none-s1"]).finished


def test_a_recorded_predictor_is_copied_in_not_built_again(tmp_path):
    from kaoffline.reproduce.predictors import check_recorded_predictor, copy_recorded_predictor

    spec, runs = _plan(tmp_path)
    e, key = spec["experiments"]["slide"], runs["slide/ca1-s0"].predictor_key
    recipe = {"datasets": e["predictor"]["datasets"], "train": e["predictor"]["train"]}
    out, source = tmp_path / "out", Path(spec["records"]) / "predictors" / key
    assert check_recorded_predictor(spec["records"], key, "FetchSlide-v4", recipe, out) is None  # no records yet
    (source / "predictor").mkdir(parents=True)
    (source / "predictor" / "model.safetensors").write_bytes(b"weights")
    (source / "recipe.json").write_text(json.dumps({"env": "FetchSlide-v4", **recipe}))
    assert check_recorded_predictor(spec["records"], key, "FetchSlide-v4", recipe, out) == source
    copy_recorded_predictor(source, out, key)
    assert (out / "predictors" / key / "predictor" / "model.safetensors").read_bytes() == b"weights"
    assert json.loads((out / "predictors" / key / "recipe.json").read_text())["env"] == "FetchSlide-v4"
    assert check_recorded_predictor(spec["records"], key, "FetchSlide-v4", recipe, out) is None  # --out has it now
    (source / "recipe.json").write_text(json.dumps({"env": "FetchSlide-v4", **recipe, "train": {"epochs": 99}}))
    with pytest.raises(SpecError, match=f"recipe.json: a predictor of another recipe under the name {key}"):
        check_recorded_predictor(spec["records"], key, "FetchSlide-v4", recipe, tmp_path / "elsewhere")


def test_the_papers_records_count_and_a_fresh_grid_starts_with_what_the_tables_lack(tmp_path):
    """experiments/paper.toml on the records committed in results/paper, into an empty --out:
    the 13 runs finished on the first machine are accepted (the same settings), and the rest
    start in the order the tables need them."""
    spec = load_spec(PAPER)
    runs = plan_runs(select(spec, str(PAPER), None, None, None), tmp_path)
    for r in runs:
        check_record(r)
    states = {r.id: run_state(r) for r in runs}
    first_machine = [
        f"{e}/{m}-s0"
        for e, ms in (
            ("push", ("none", "ca1", "ca2")),
            ("slide", ("none", "ca1", "ca2", "zone")),
            ("slide-far", ("none", "ca1", "ca2")),
        )
        for m in ms
    ] + [f"push/{m}-s1" for m in ("none", "ca1", "ca2")]
    assert all(states[i].finished and states[i].source == "record" for i in first_machine)
    # the numbers are the records' own: slide/ca1-s0's best policy 765 of 1000
    ev = json.loads((ROOT / "results/paper/runs/slide/ca1-s0/eval-best/eval.json").read_text())
    assert ev["successes"] == 765 and ev["n_episodes"] == 1000
    order = (
        [f"slide/{m}-s1" for m in ("none", "ca1", "ca2", "zone")]
        + [f"slide-far/{m}-s1" for m in ("none", "ca1", "ca2")]
        + [f"push/{m}-s2" for m in ("none", "ca1", "ca2")]
        + ["slide-fp32/ca1-s0"]
    )
    pending = [r.id for r in runs if not states[r.id].finished]
    assert pending == [i for i in order if not states[i].finished]
    assert set(pending) | set(first_machine) | {i for i in order if states[i].finished} == {r.id for r in runs}


def test_grid_runs_lists_hyphenated_methods(tmp_path):
    """oracle-ca1-s0 is a run like none-s0 (the export once dropped it); other folders are not."""
    import json

    from kaoffline.reproduce.export import grid_runs

    (tmp_path / "spec.json").write_text(json.dumps({"experiments": {"x": {}}}))
    for name in ("none-s0", "oracle-ca1-s2", "ca2-s1", "notes", "oracle-ca1-sx"):
        (tmp_path / "x" / name).mkdir(parents=True)
        (tmp_path / "x" / name / "progress.csv").write_text("epoch\n1\n")
    assert [d.name for d in grid_runs(tmp_path)] == ["ca2-s1", "none-s0", "oracle-ca1-s2"]
