"""`ka reproduce` end to end on a local Ray: a tiny FetchReach grid (2 methods x 2 seeds), real
envs, real Tune trials; and the refusals that must come before Ray starts."""

import hashlib
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd
import pytest
from conftest import tree_bytes
from reproduce_helpers import (
    TINY_SPEC,
    epochs_of,
    ka_reproduce,
    kill_ray_processes,
    one_line_error,
    ray_processes,
    ray_tmp,  # noqa: F401  (a fixture)
    wait_for,
    write_spec,
)

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def grid(tmp_path_factory):
    """One real invocation of the tiny grid; the tests below look at what it left."""
    ray_dir = tempfile.mkdtemp(prefix="kr", dir="/tmp")
    root = tmp_path_factory.mktemp("grid")
    spec, out = write_spec(root), root / "out"
    start = time.monotonic()
    r = ka_reproduce(ray_dir, spec, "--out", out, "--no-progress")
    seconds = time.monotonic() - start
    yield {"spec": spec, "out": out, "result": r, "seconds": seconds, "ray_tmp": ray_dir}
    kill_ray_processes(ray_dir)
    shutil.rmtree(ray_dir, ignore_errors=True)


@pytest.mark.timeout(600)
def test_tiny_grid_trains_evaluates_and_reports(grid):
    r, out = grid["result"], grid["out"]
    assert r.returncode == 0, r.stdout + r.stderr
    assert "done: 4 runs trained and evaluated" in r.stdout
    assert "Traceback" not in r.stderr and "ERROR" not in r.stderr, r.stderr
    for run in ("none-s0", "ca1-s0", "none-s1", "ca1-s1"):
        d = out / "reach" / run
        assert epochs_of(d) == [1, 2], run
        for which in ("best", "last"):
            ev = json.loads((d / f"eval-{which}" / "eval.json").read_text())
            assert ev["n_episodes"] == 10 and ev["env_id"] == "FetchReach-v4"
            assert ev["policy"] == str(d / "checkpoints" / which)
            assert json.loads((d / f"eval-{which}" / "evaluated.json").read_text())["epochs_trained"] == 2
        config = json.loads((d / "config.json").read_text())
        assert config["seed"] == int(run[-1]) and config["ca"] == run.split("-")[0] and config["her"] == "final"
        assert config["cycles"] == 2 and config["epochs"] == 2 and config["datasets"] == []
    # the CA runs share the one predictor built for the recipe
    predictors = list((out / "predictors").iterdir())
    assert [p.name for p in predictors if not p.name.startswith(".")] == [
        json.loads((out / "reach" / "ca1-s0" / "config.json").read_text())["predictor"].split("/")[-2]
    ]
    assert json.loads((out / "reach" / "none-s0" / "config.json").read_text())["predictor"] is None
    # the report: one row per method, next to the paper's numbers
    results = pd.read_csv(out / "report" / "results.csv")
    assert list(results.method) == ["none", "ca1"] and list(results.best_n) == [2, 2]
    md = (out / "report" / "report.md").read_text()
    assert "| none | 90.00 +- 1.00 |" in md and "| ca1 | 95.00 +- 2.00 |" in md
    assert (out / "report" / "reach" / "curves.png").exists()
    assert json.loads((out / "spec.json").read_text())["experiments"]["reach"]["methods"] == ["none", "ca1"]
    # Ray shut down with the command: its last helper processes exit within seconds (longer on a busy machine)
    wait_for(lambda: ray_processes(grid["ray_tmp"]) == [], 60, "Ray's processes to exit after the command")
    print(f"tiny grid: {grid['seconds']:.0f} s")


def _runs_and_predictors(out):
    # not the report (rebuilt), Tune's folder, or the lock files (they name their last holder)
    return {p: b for p, b in tree_bytes(out).items() if not p.startswith(("report", "ray")) and not p.endswith(".lock")}


@pytest.mark.timeout(120)
def test_second_invocation_does_nothing_and_says_so(grid):
    before = _runs_and_predictors(grid["out"])
    r = ka_reproduce(grid["ray_tmp"], grid["spec"], "--out", grid["out"], "--no-progress")
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("nothing to do: all 4 selected runs are finished"), r.stdout
    assert len(list((grid["out"] / "ray").iterdir())) == 1, "a second Tune experiment"
    assert _runs_and_predictors(grid["out"]) == before
    r = ka_reproduce(grid["ray_tmp"], grid["spec"], "--out", grid["out"], "--report-only")
    assert r.returncode == 0 and "report rebuilt" in r.stdout, r.stderr


@pytest.mark.timeout(120)
def test_an_out_of_another_spec_is_refused_naming_the_first_difference(grid, tmp_path):
    other = write_spec(
        tmp_path, TINY_SPEC.replace("batches = 2", "batches = 3").replace("min_nominations = 2", "min_nominations = 3")
    )
    before = tree_bytes(grid["out"])
    r = ka_reproduce(grid["ray_tmp"], other, "--out", grid["out"], "--no-progress")
    one_line_error(r, f"{grid['out']}/spec.json", "[reach] min_nominations is 2 there, 3 in", "choose another --out")
    assert tree_bytes(grid["out"]) == before


@pytest.mark.timeout(60)
def test_spec_error_never_starts_ray_and_is_one_line(tmp_path, ray_tmp):  # noqa: F811 (the fixture, imported to register it)
    bad = write_spec(tmp_path, TINY_SPEC.replace('methods = ["none", "ca1"]', 'methods = ["none", "ca3"]'))
    r = ka_reproduce(ray_tmp, bad, "--out", tmp_path / "out")
    line = one_line_error(r, str(bad), "[reach] methods: ca3: expected one of none, ca1, ca2, zone")
    assert line.startswith("ka reproduce: error: ")
    assert r.returncode == 2
    assert not (tmp_path / "out").exists()
    assert not list(Path(ray_tmp).iterdir()), "a Ray session was started"
    for args, words in (
        (("--only", "reach,slide"), ("--only slide: no such experiment",)),
        (("--seeds", "0,x"), ("--seeds 0,x: expected a comma-separated list of whole numbers",)),
        (("--epochs", "0"), ("--epochs 0",)),
        (("--report-only",), ("spec.json: missing",)),
    ):
        r = ka_reproduce(ray_tmp, write_spec(tmp_path), "--out", tmp_path / "out", *args)
        one_line_error(r, *words)
        assert not (tmp_path / "out").exists()
    assert not list(Path(ray_tmp).iterdir())


@pytest.mark.timeout(60)
def test_unreachable_address_is_one_line_within_seconds(tmp_path, ray_tmp):  # noqa: F811 (the fixture)
    import socket

    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    start = time.monotonic()
    r = ka_reproduce(ray_tmp, write_spec(tmp_path), "--out", tmp_path / "out", "--address", f"127.0.0.1:{port}")
    assert time.monotonic() - start < 20
    one_line_error(r, f"--address 127.0.0.1:{port}: no Ray cluster answers there")
    assert not (tmp_path / "out").exists()


def _report_without_header(md: str) -> list[str]:
    # the header names the spec file; the records paragraph (a line and a blank) says where the records are
    return md.split("\n", 1)[1].replace(
        next((p for p in md.split("\n\n") if "read from the records in" in p), "@") + "\n\n", ""
    )


@pytest.mark.timeout(300)
def test_an_exported_grid_is_not_trained_again_and_gives_the_same_report(grid, tmp_path):
    """The grid exported as records, its folder gone: the same spec naming the records trains
    nothing and rebuilds the same report; a record of another setting is refused with one line."""
    from kaoffline.reproduce.export import export_grid

    assert grid["result"].returncode == 0, grid["result"].stderr
    records = tmp_path / "records"
    export_grid(grid["out"], records)
    exported = sorted(str(p.relative_to(records / "runs")) for p in (records / "runs").rglob("*") if p.is_file())
    assert exported == sorted(
        f"reach/{run}/{f}"
        for run in ("none-s0", "ca1-s0", "none-s1", "ca1-s1")
        for f in (
            "config.json",
            "progress.csv",
            "eval-best/eval.json",
            "eval-best/episodes.npz",
            "eval-best/evaluated.json",
            "eval-last/eval.json",
            "eval-last/episodes.npz",
            "eval-last/evaluated.json",
        )
    )
    key = json.loads((grid["out"] / "reach" / "ca1-s0" / "config.json").read_text())["predictor"].split("/")[-2]
    assert (records / "predictors" / key / "predictor").is_dir()
    spec = write_spec(tmp_path, 'records = "records"\n' + TINY_SPEC)
    # a new machine: the grid folder copied nowhere, only the records
    out = tmp_path / "new-machine"
    r = ka_reproduce(grid["ray_tmp"], spec, "--out", out, "--no-progress")
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.startswith("nothing to do: all 4 selected runs are finished"), r.stdout
    assert sorted(p.name for p in out.iterdir()) == ["report", "spec.json"], "something was trained or built"
    before, after = grid["out"] / "report", out / "report"
    assert _report_without_header((after / "report.md").read_text()) == _report_without_header(
        (before / "report.md").read_text()
    )
    assert "4 of the finished runs are read from the records in" in (after / "report.md").read_text()
    assert (after / "results.csv").read_bytes() == (before / "results.csv").read_bytes()
    runs_before, runs_after = pd.read_csv(before / "runs.csv"), pd.read_csv(after / "runs.csv")
    assert list(runs_before.source) == ["run"] * 4 and list(runs_after.source) == ["record"] * 4
    pd.testing.assert_frame_equal(runs_before.drop(columns="source"), runs_after.drop(columns="source"))
    # the figures are drawn from the same numbers: the same bytes
    pictures = sorted(p.name for p in (before / "reach").iterdir())
    assert "dot-maps-ca1.png" in pictures and sorted(p.name for p in (after / "reach").iterdir()) == pictures
    for name in pictures:
        assert (after / "reach" / name).read_bytes() == (before / "reach" / name).read_bytes(), name
    # --report-only from the records alone, on a folder where nothing ran
    r = ka_reproduce(grid["ray_tmp"], spec, "--out", tmp_path / "report-only", "--report-only")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "report-only" / "report" / "results.csv").read_bytes() == (before / "results.csv").read_bytes()

    # the zoo: every finished run's best policy by its name, exported by scripts/export_policy.py
    from kaoffline.reproduce.export import finished_policies

    found = finished_policies(grid["out"])
    assert [(run.name, name) for run, name in found] == [
        (f"{m}-s{s}", f"fetchreach-all-{m}-s{s}-fp32") for m in ("ca1", "none") for s in (0, 1)
    ]
    run, name = found[0]
    done = subprocess.run(
        [
            sys.executable,
            str(ROOT / "scripts" / "export_policy.py"),
            "--run",
            str(run),
            "--out",
            str(tmp_path / "policies" / name),
        ],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr
    provenance = json.loads((tmp_path / "policies" / name / "provenance.json").read_text())
    weights = (run / "checkpoints" / "best" / "policy.safetensors").read_bytes()
    assert (
        provenance["sha256"] == hashlib.sha256(weights).hexdigest()
        and provenance["train_config"]["precision"] == "fp32"
    )
    assert provenance["evaluation"]["n_episodes"] == 10

    # a record of another setting: refused, naming its file and the setting, before anything is written
    config = records / "runs" / "reach" / "ca1-s1" / "config.json"
    config.write_text(json.dumps({**json.loads(config.read_text()), "batches": 3}))
    for args in ((), ("--report-only",)):
        r = ka_reproduce(grid["ray_tmp"], spec, "--out", tmp_path / "refused", *args)
        one_line_error(
            r,
            str(config),
            "the record of reach/ca1-s1 was trained with batches=3, the spec asks for batches=2",
            "not mixed into this grid",
        )
        assert not (tmp_path / "refused").exists()

    # without that record, only its run trains, crediting with the recorded predictor (copied in,
    # not built again): the same bytes, so the same run and the same table as the first grid's
    shutil.rmtree(config.parent)
    again = tmp_path / "one-run"
    r = ka_reproduce(grid["ray_tmp"], spec, "--out", again, "--no-progress")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "3 runs are finished in the records of" in r.stdout and "1 of 4 runs to do" in r.stdout, r.stdout
    assert "building" not in r.stdout, r.stdout
    assert sorted(p.name for p in (again / "reach").iterdir() if not p.name.startswith(".")) == ["ca1-s1"]
    model = records / "predictors" / key / "predictor" / "model.safetensors"
    assert (again / "predictors" / key / "predictor" / "model.safetensors").read_bytes() == model.read_bytes()
    assert (again / "report" / "results.csv").read_bytes() == (before / "results.csv").read_bytes()
