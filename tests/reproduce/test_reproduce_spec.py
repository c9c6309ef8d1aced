"""The spec, pure: parsing, one-line errors naming the file and key, the run list, one --out per grid."""

from pathlib import Path

import pytest
from reproduce_helpers import TINY_SPEC

from kaoffline.errors import KaError
from kaoffline.reproduce.spec import (
    SpecError,
    check_same_grid,
    load_spec,
    parse_spec,
    plan_runs,
    recorded_grid,
    select,
)

PAPER = Path(__file__).resolve().parents[2] / "experiments" / "paper.toml"


def test_paper_grid_order_budget_and_shared_predictor(tmp_path):
    spec = load_spec(PAPER)
    runs = plan_runs(select(spec, str(PAPER), None, None, None), tmp_path)
    ids = [r.id for r in runs]
    slide_s0 = [f"slide/{m}-s0" for m in ("none", "ca1", "ca2", "zone")] + [
        f"slide-far/{m}-s0" for m in ("none", "ca1", "ca2")
    ]
    slide_s1 = [i.replace("-s0", "-s1") for i in slide_s0]
    push = [[f"push/{m}-s{s}" for m in ("none", "ca1", "ca2")] for s in (0, 1, 2)]
    # the fp32 control after every queued seed (priority 1)
    assert ids == push[0] + slide_s0 + push[1] + slide_s1 + push[2] + ["slide-fp32/ca1-s0"]
    by_id = {r.id: r for r in runs}
    # one arithmetic for the tables: the precision seed 0 trained in, pinned; the control in fp32
    assert {r.train["precision"] for r in runs if r.experiment != "slide-fp32"} == {"bf16"}
    assert (
        by_id["slide-fp32/ca1-s0"].train["precision"] == "fp32" and "precision" in by_id["slide-fp32/ca1-s0"].spec_keys
    )
    assert by_id["slide-fp32/ca1-s0"].predictor_key == by_id["slide/ca1-s0"].predictor_key
    # both Slide experiments share one predictor; Push has its own; `none` needs none
    assert by_id["slide/ca1-s0"].predictor_key == by_id["slide-far/ca2-s1"].predictor_key
    assert by_id["push/ca1-s0"].predictor_key not in (None, by_id["slide/ca1-s0"].predictor_key)
    assert by_id["slide/none-s0"].predictor_key is None and by_id["slide/none-s0"].train["predictor"] is None
    far = by_id["slide-far/ca2-s1"].train
    assert (far["env_id"], far["zone"], far["workers"], far["her"], far["epochs"], far["seed"]) == (
        "FetchSlide-v4",
        "far",
        4,
        "final",
        200,
        1,
    )
    assert (far["distribution_length"], far["offset_length"], far["min_nominations"], far["datasets"]) == (
        5,
        None,
        2,
        [],
    )
    assert far["predictor"] == str(tmp_path / "predictors" / by_id["slide-far/ca2-s1"].predictor_key / "predictor")
    assert Path(by_id["push/ca2-s2"].dir) == tmp_path / "push" / "ca2-s2"


def test_part_trained_runs_start_before_unstarted_ones_of_their_priority(tmp_path):
    from kaoffline.reproduce.driver import start_order
    from kaoffline.reproduce.runs import RunState

    spec = select(load_spec(PAPER), str(PAPER), None, None, None)
    runs = plan_runs(spec, tmp_path)
    # seed 0 finished; push s2 none / ca1 at epoch 68 of 200 (checkpoints kept); the control part-trained
    states = {r.id: RunState(0, r.epochs, (False, False)) for r in runs}
    for r in runs:
        if r.seed == 0 and r.experiment != "slide-fp32":
            states[r.id] = RunState(r.epochs, r.epochs, (True, True))
    for i in ("push/none-s2", "push/ca1-s2", "slide-fp32/ca1-s0"):
        states[i] = RunState(68, 200, (False, False))
    ids = [r.id for r in start_order(runs, states, spec)]
    push_s1 = [f"push/{m}-s1" for m in ("none", "ca1", "ca2")]
    slide_s1 = [f"slide/{m}-s1" for m in ("none", "ca1", "ca2", "zone")] + [
        f"slide-far/{m}-s1" for m in ("none", "ca1", "ca2")
    ]
    # otherwise the plan's order; the control keeps its priority (1): part-trained, it still waits
    assert ids == ["push/none-s2", "push/ca1-s2", *push_s1, *slide_s1, "push/ca2-s2", "slide-fp32/ca1-s0"]
    recipe = spec["experiments"]["slide"]["predictor"]
    assert recipe["datasets"] == [
        {
            "policy": "scripted-random-strike",
            "episodes": 5000,
            "seed": 0,
            "noise_std": 0.1,
            "random_eps": 0.0,
            "zone": "all",
        }
    ]
    assert recipe["train"]["epochs"] == 20 and recipe["train"]["lr"] == 1e-3
    assert spec["experiments"]["push"]["paper"]["ca2"] == [88.83, 7.25]
    assert all(e["eval_episodes"] == 1000 for e in spec["experiments"].values())


def test_selection_and_epochs(tmp_path):
    spec = load_spec(PAPER)
    runs = plan_runs(select(spec, "p", ["slide-far"], [1], 3), tmp_path)
    assert [r.id for r in runs] == ["slide-far/none-s1", "slide-far/ca1-s1", "slide-far/ca2-s1"]
    assert {r.epochs for r in runs} == {3} and {r.train["epochs"] for r in runs} == {3}
    assert [r.id for r in plan_runs(select(spec, "p", None, [2], None), tmp_path)] == [
        f"push/{m}-s2" for m in ("none", "ca1", "ca2")
    ]
    with pytest.raises(SpecError, match="--only slid: no such experiment"):
        select(spec, "p", ["slid"], None, None)
    with pytest.raises(SpecError, match="--seeds 2: no selected experiment has seed 2"):
        select(spec, "p", ["slide"], [2], None)
    with pytest.raises(SpecError, match="--epochs 0"):
        select(spec, "p", None, None, 0)


def _bad(text: str, tmp_path) -> str:
    path = tmp_path / "x.toml"
    path.write_text(text)
    with pytest.raises(SpecError) as e:
        load_spec(path)
    assert isinstance(e.value, KaError)  # the CLI prints it as one line, exit 2
    message = str(e.value)
    assert "\n" not in message and message.startswith(f"{path}: "), message
    return message


@pytest.mark.parametrize(
    "old, new, expected",
    [
        (
            'methods = ["none", "ca1"]',
            'methods = ["none", "ca3"]',
            "[reach] methods: ca3: expected one of none, ca1, ca2, zone",
        ),
        ('env = "FetchReach-v4"', 'env = "FetchFly-v9"', "[reach] env: FetchFly-v9: unknown env id, expected one of"),
        ('zone = "all"', 'zone = "middle"', "[reach] zone: middle: expected one of all, near, far"),
        ('zone = "all"', 'zone = "far"', "[reach] zone: far: FetchReach-v4 has no goal zones"),
        # a default is checked in the experiment that takes it
        ('her = "final"', 'her = "past"', "[reach] her: past: expected one of future, final, none"),
        ("workers = 1", "workers = 0", "[reach] workers: 0: expected a positive whole number"),
        ("workers = 1", "workers = 1\ntrial_cpus = 0", "[reach] trial_cpus: 0: expected a positive whole number"),
        (
            'offset_length = "auto"',
            'offset_length = "soon"',
            "[reach] offset_length: soon: expected auto or a positive whole number",
        ),
        ("seeds = [0, 1]", "seeds = [0, 0]", "[reach] seeds: a seed is listed twice"),
        ("seeds = [0, 1]", "seeds = [0, -1]", "[reach] seeds: -1: expected a whole number, 0 or more"),
        # the training settings, by PolicyTrainConfig's declared bounds and choices
        ("cycles = 2", "cycles = 0", "[reach] cycles: 0: expected a positive whole number"),
        # an objective's own setting on another objective (here the online ddpg) is refused, not ignored
        (
            "cycles = 2",
            "cycles = 2\nwgcsl_filter = 80.0",
            "[reach] wgcsl_filter: 80.0: only objective wgcsl reads it, and this one's is ddpg",
        ),
        # the critic's target settings, on an objective with no critic (the registry's CRITIC_OPTIONS)
        (
            "cycles = 2",
            'cycles = 2\nobjective = "gcsl"\npolyak = 0.9',
            "[reach] polyak: 0.9: only objective ddpg or td3bc or td3bc-twin or wgcsl reads it, and this one's is gcsl",
        ),
        ('precision = "fp32"', 'precision = "fp16"', "[reach] precision: fp16: expected one of auto, fp32, bf16"),
        (
            "cycles = 2",
            "cycles = 2\nlearner_threads = 0",
            "[reach] learner_threads: 0: expected a positive whole number",
        ),
        (
            'predictor = "tiny"',
            'predictor = "huge"',
            "[reach] predictor: unknown predictor 'huge', expected one of tiny",
        ),
        ('predictor = "tiny"\n', "", "[reach] predictor: missing: the methods ca1 credit with a predictor"),
        (
            "eval_episodes = 10",
            "",
            "[reach] eval_episodes: missing (set it here, in its [groups.NAME] or in [defaults])",
        ),
        ("cycles = 2", "cycles = 2\nlearning_rate = 3", "[defaults] learning_rate: unknown key, expected one of"),
        ("seed = 1 }", 'seed = 1, colour = "red" }', "[predictors.tiny] datasets[0].colour: unknown key"),
        (
            'policy = "random"',
            'policy = "scripted"',
            "[predictors.tiny] datasets[0] (for [reach], FetchReach-v4): policy scripted: no scripted expert",
        ),
        ("lr = 1e-3, ", "", "[predictors.tiny] train.lr: missing"),
        (
            "paper = { none = [90.0, 1.0], ca1 = [95.0, 2.0] }",
            "paper = { none = 90.0 }",
            "[reach] paper.none: 90.0: expected [mean, std]",
        ),
        ("[experiments.reach]", "[experiments.report]", "[experiments.report]: the name must be"),
        ("[defaults]", "[defaults]\nfoo = 1", "[defaults] foo: unknown key"),
        (
            "[defaults]",
            "colour = 1\n[defaults]",
            "[top level] colour: unknown key, expected one of defaults, groups, predictors, datasets, experiments",
        ),
        ("[defaults]", "records = 3\n[defaults]", "[top level] records: 3: expected a folder, relative to the spec"),
        (
            'predictor = "tiny"\n',
            'predictor = "tiny"\ncompare_with = "reach"\n',
            "[reach] compare_with: 'reach': expected the name of another experiment",
        ),
        (
            'predictor = "tiny"\n',
            'predictor = "tiny"\ncompare_with = "slide"\n',
            "[reach] compare_with: no experiment 'slide'",
        ),
        (
            'predictor = "tiny"\n',
            'predictor = "tiny"\ngroup = "far"\n',
            "[reach] group: 'far': the spec has no [groups.NAME]",
        ),
        (
            "[experiments.reach]",
            '[groups.near]\nzone = "near"\n[experiments.reach]\ngroup = "far"',
            "[reach] group: unknown group 'far', expected one of near",
        ),
        ("[experiments.reach]", "[groups.near]\ncolour = 1\n[experiments.reach]", "[groups.near] colour: unknown key"),
        ("[defaults]", "groups = 1\n[defaults]", "[top level] groups: expected a table, got int"),
    ],
)
def test_bad_spec_is_one_line_naming_the_file_and_key(tmp_path, old, new, expected):
    assert old in TINY_SPEC
    message = _bad(TINY_SPEC.replace(old, new, 1), tmp_path)
    assert expected in message, message


def test_a_group_sits_over_the_defaults_and_under_the_experiment(tmp_path):
    grouped = TINY_SPEC.replace(
        "[experiments.reach]",
        '[groups.quick]\neval_episodes = 4\nseeds = [3]\ncycles = 1\n\n[experiments.reach]\ngroup = "quick"\nseeds = [5]',
    ).replace("seeds = [0, 1]\n", "")
    spelled_out = TINY_SPEC.replace(
        "[experiments.reach]", "[experiments.reach]\neval_episodes = 4\nseeds = [5]\ncycles = 1"
    ).replace("seeds = [0, 1]\n", "")
    a, b = tmp_path / "grouped.toml", tmp_path / "spelled.toml"
    a.write_text(grouped)
    b.write_text(spelled_out)
    reach = load_spec(a)["experiments"]["reach"]
    # the group's eval_episodes and cycles over the defaults' 10 and 2, the experiment's seeds over the group's
    assert (reach["eval_episodes"], reach["training"]["cycles"], reach["seeds"], reach["her"]) == (4, 1, [5], "final")
    assert "group" not in reach
    assert reach == load_spec(b)["experiments"]["reach"]


def test_unreadable_and_invalid_toml(tmp_path):
    with pytest.raises(SpecError, match="cannot read the spec"):
        load_spec(tmp_path / "missing.toml")
    assert "not valid TOML" in _bad("[experiments\n", tmp_path)


def test_one_out_one_grid():
    spec = parse_spec(TINY_SPEC, "a.toml")
    same = parse_spec(
        TINY_SPEC.replace("seeds = [0, 1]", "seeds = [0, 1, 2]")
        .replace("epochs = 2", "epochs = 9")
        .replace('"none", "ca1"', '"none", "ca1", "ca2"')
        .replace("tiny", "small"),
        "b.toml",
    )
    check_same_grid(spec, same, "out/spec.json", "b.toml")  # more seeds, methods, epochs; a recipe renamed
    with pytest.raises(SpecError) as e:
        check_same_grid(
            spec, parse_spec(TINY_SPEC.replace("batches = 2", "batches = 3"), "b.toml"), "out/spec.json", "b.toml"
        )
    assert str(e.value) == (
        "out/spec.json: [reach] training.batches is 2 there, 3 in b.toml: this --out holds runs "
        "of the other setting; choose another --out"
    )
    with pytest.raises(SpecError, match=r"\[reach\] predictor.datasets\[0\].episodes is 6 there, 7 in b.toml"):
        check_same_grid(spec, parse_spec(TINY_SPEC.replace("episodes = 6", "episodes = 7"), "b.toml"), "o", "b.toml")


def test_recorded_epochs_are_the_last_asked():
    spec = parse_spec(
        TINY_SPEC.replace(
            "[experiments.reach]",
            '[experiments.other]\nenv = "FetchReach-v4"\nzone = "all"\n'
            'workers = 1\nmethods = ["none"]\nseeds = [0]\n\n[experiments.reach]',
        ),
        "a.toml",
    )
    first = recorded_grid(None, spec, select(spec, "a", None, None, 5), epochs_given=True)
    assert {n: e["epochs"] for n, e in first["experiments"].items()} == {"other": 5, "reach": 5}
    # --only reach with the spec's epochs: reach gets the spec's 2, other keeps the recorded 5
    second = recorded_grid(first, spec, select(spec, "a", ["reach"], None, None), epochs_given=False)
    assert {n: e["epochs"] for n, e in second["experiments"].items()} == {"other": 5, "reach": 2}
    # an experiment the spec no longer has stays recorded (a spec that brings it back is checked against it)
    only_reach = parse_spec(TINY_SPEC, "b.toml")
    third = recorded_grid(second, only_reach, select(only_reach, "b", None, None, None), epochs_given=False)
    assert set(third["experiments"]) == {"other", "reach"}


def test_trial_cpus_decide_the_trials_resources_and_may_change(tmp_path):
    spec = parse_spec(TINY_SPEC.replace("workers = 1", "workers = 1\ntrial_cpus = 1"), "s.toml")
    assert {r.trial_cpus for r in plan_runs(spec, tmp_path)} == {1}
    assert {r.trial_cpus for r in plan_runs(parse_spec(TINY_SPEC, "s.toml"), tmp_path)} == {None}
    check_same_grid(recorded_grid(None, spec, spec, False), parse_spec(TINY_SPEC, "s.toml"), "spec.json", "s.toml")


@pytest.mark.parametrize("path", sorted(PAPER.parent.glob("*.toml")), ids=lambda p: p.name)
def test_every_committed_spec_loads_and_its_records_are_accepted(tmp_path, path, monkeypatch):
    from kaoffline.reproduce.runs import check_record, run_state

    monkeypatch.chdir(PAPER.parents[1])  # records and policies are relative to the spec
    spec = load_spec(path)
    runs = plan_runs(select(spec, str(path), None, None, None), tmp_path)
    for r in runs:
        check_record(r)  # a record made with other settings than its spec's run is refused
    finished = {r.id for r in runs if run_state(r).finished}
    if path.name == "offline-full-budget.toml":  # each of its runs is committed at the full 100 epochs
        assert finished == {
            "push-medium-td3bc/none-s0",
            "push-medium-wgcsl-filter/none-s0",
            "slide-weak-wgcsl-filter/none-s0",
        }
        assert {r.epochs for r in runs} == {100}
