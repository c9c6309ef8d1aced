"""Every command checks its settings before anything is read, drawn or written: a bad value is one
line on stderr, exit 2, no output folder, nothing printed before it (no progress bar). The
commands run with their progress bars on, as a user would."""

import pytest

from kaoffline.cli.main import main


def run_ka(capsys, *argv) -> tuple[int, str, str]:
    try:
        code = main([str(a) for a in argv])
    except SystemExit as e:  # argparse's own errors
        code = e.code
    out, err = capsys.readouterr()
    return code, out, err


def refused(capsys, tmp_path, argv, *words):
    code, out, err = run_ka(capsys, *argv)
    assert code == 2, (code, out, err)
    assert out == "", out  # no bar, no line before the error
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    for w in words:
        assert w in lines[0], lines[0]
    assert not (tmp_path / "out").exists()
    return lines[0]


@pytest.mark.parametrize(
    "extra, words",
    [
        (["--env", "FetchPush-v4", "--zone", "far"], ["--zone far", "FetchPush-v4 has no goal zones"]),
        (["--env", "FetchFly-v9"], ["--env FetchFly-v9", "expected one of"]),
        (["--env", "FetchPush-v4", "--flush-every", "0"], ["--flush-every 0", "positive whole number"]),
        (["--env", "FetchPush-v4", "--random-eps", "1.5"], ["--random-eps 1.5", "from 0 to 1"]),
        (["--env", "FetchPush-v4", "--noise-std", "-0.1"], ["--noise-std -0.1", "0 or more"]),
        (["--env", "FetchPush-v4", "--format", "zip"], ["--format zip", "lerobot, mcap, both"]),
        (["--env", "FetchPush-v4", "--episodes", "0"], ["--episodes 0: expected a positive number of episodes"]),
        (["--env", "FetchPush-v4", "--episodes", "many"], ["--episodes", "invalid int value: 'many'"]),
    ],
)
def test_collect(capsys, tmp_path, extra, words):
    argv = ["collect", "--out", tmp_path / "out", *extra]
    if "--episodes" not in extra:
        argv += ["--episodes", "2"]
    line = refused(capsys, tmp_path, argv, *words)
    assert line.startswith("ka collect")


@pytest.mark.parametrize(
    "extra, words",
    [
        (["--horizon", "0"], ["--horizon 0", "positive whole number"]),
        (["--epochs", "-1"], ["--epochs -1", "positive whole number"]),
        (["--lr", "0"], ["--lr 0.0", "above 0"]),
        (["--batch-size", "x"], ["--batch-size", "invalid int value"]),
    ],
)
def test_train_predictor(capsys, tmp_path, extra, words):
    # the dataset does not exist: the setting is refused before it is looked for
    refused(
        capsys,
        tmp_path,
        ["train", "predictor", "--dataset", tmp_path / "none", "--out", tmp_path / "out", *extra],
        *words,
    )


@pytest.mark.parametrize(
    "extra, words",
    [
        (["--env", "FetchPush-v4", "--zone", "near"], ["--zone near", "FetchPush-v4 has no goal zones"]),
        (["--env", "FetchPush-v4", "--ca", "ca3"], ["--ca ca3", "expected one of none, ca1, ca2, zone"]),
        (["--env", "FetchPush-v4", "--her", "past"], ["--her past", "future, final, none"]),
        (["--env", "FetchPush-v4", "--offset-length", "0"], ["--offset-length 0", "auto or a positive whole number"]),
        (
            ["--env", "FetchPush-v4", "--offset-length", "some"],
            ["--offset-length", "'some': expected auto or a whole number"],
        ),
        (
            ["--env", "FetchPush-v4", "--distribution-length", "0"],
            ["--distribution-length 0: expected a positive whole number"],
        ),
        (
            ["--env", "FetchPush-v4", "--min-nominations", "0"],
            ["--min-nominations 0: expected a positive whole number"],
        ),
        (["--env", "FetchPush-v4", "--cycles", "0"], ["--cycles 0: expected a positive whole number"]),
        (["--env", "FetchPush-v4", "--random-eps", "2"], ["--random-eps 2.0", "from 0 to 1"]),
        (["--env", "FetchPush-v4", "--precision", "fp8"], ["--precision fp8", "auto, fp32, bf16"]),
        (["--env", "FetchPush-v4", "--ca", "ca1", "--dataset", "d"], ["--ca ca1", "--predictor"]),
        (["--env", "FetchPush-v4", "--mode", "offline"], ["--mode offline", "--dataset"]),
        (["--out-of-nowhere", "1", "--env", "FetchPush-v4"], ["unrecognized arguments: --out-of-nowhere"]),
    ],
)
def test_train_policy(capsys, tmp_path, extra, words):
    refused(capsys, tmp_path, ["train", "policy", "--out", tmp_path / "out", *extra], *words)


def test_train_policy_without_required_options(capsys, tmp_path):
    line = refused(capsys, tmp_path, ["train", "policy"], "required", "--env", "--out")
    assert line.startswith("ka train policy: error:")


@pytest.mark.parametrize(
    "extra, words",
    [
        (["--strategy", "none"], ["--strategy none", "expected one of ca1, ca2, zone"]),
        (["--strategy", "ca3"], ["--strategy ca3", "expected one of ca1, ca2, zone"]),
        (["--strategy", "ca1", "--distribution-length", "0"], ["--distribution-length 0", "positive whole number"]),
        (["--strategy", "ca2", "--offset-length", "-2"], ["--offset-length -2", "auto or a positive whole number"]),
        (["--strategy", "ca2", "--min-nominations", "0"], ["--min-nominations 0: expected a positive whole number"]),
    ],
)
def test_annotate(capsys, tmp_path, extra, words):
    # neither the dataset nor the predictor exists: the setting is refused first
    refused(
        capsys,
        tmp_path,
        [
            "annotate",
            "--dataset",
            tmp_path / "none",
            "--predictor",
            tmp_path / "nopred",
            "--out",
            tmp_path / "out",
            *extra,
        ],
        *words,
    )


@pytest.mark.parametrize(
    "extra, words",
    [
        (["--env", "FetchPush-v4", "--zone", "far"], ["--zone far", "FetchPush-v4 has no goal zones"]),
        (
            ["--env", "FetchFly-v9"],
            [
                "--env FetchFly-v9: unknown env id, expected one of FetchReach-v4, FetchPush-v4, "
                "FetchPickAndPlace-v4, FetchSlide-v4"
            ],
        ),
        (["--env", "FetchPush-v4", "--episodes", "0"], ["--episodes 0: expected a positive whole number"]),
    ],
)
def test_eval(capsys, tmp_path, extra, words):
    refused(capsys, tmp_path, ["eval", "--policy", tmp_path / "nopolicy", "--out", tmp_path / "out", *extra], *words)


def test_an_input_error_after_the_checks_still_comes_before_any_bar(capsys, tmp_path):
    # a dataset that does not exist is found out while reading, before the first epoch: the bar
    # (drawn from the first update on) never started
    refused(
        capsys,
        tmp_path,
        ["train", "predictor", "--dataset", tmp_path / "none", "--out", tmp_path / "out"],
        f"{tmp_path / 'none' / 'meta' / 'info.json'}: not found (expected a LeRobot v3.0 dataset folder)",
    )
    refused(
        capsys,
        tmp_path,
        [
            "eval",
            "--policy",
            tmp_path / "nopolicy",
            "--env",
            "FetchPush-v4",
            "--episodes",
            "3",
            "--out",
            tmp_path / "out",
        ],
        f"{tmp_path / 'nopolicy'}: no policy.safetensors here or under checkpoints/best "
        "(expected a `ka train policy` run directory or checkpoint)",
    )
