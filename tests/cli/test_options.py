"""The command line's options come from the config dataclasses: the same defaults, the flags and
dests the scripts use, every default in `--help`, and each command's own description."""

import argparse
import dataclasses

import pytest

from kaoffline.cli.main import build_parser
from kaoffline.settings import config_from_args


def subparser(*names):
    p = build_parser()
    for name in names:
        p = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction)).choices[name]
    return p.filled()


def all_subcommands(p=None, path=()):
    p = p or build_parser()
    subs = [a for a in p._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield path, p.filled()
    for a in subs:
        for name, child in a.choices.items():
            yield from all_subcommands(child.filled(), (*path, name))


def configs():
    from kaoffline.annotate import DecisiveConfig
    from kaoffline.collect import CollectConfig
    from kaoffline.credit import CreditConfig
    from kaoffline.predictor.train import TrainConfig
    from kaoffline.rl.config import PolicyTrainConfig

    # (subcommand, config class, the required options, the config those give, options that are no field)
    return [
        (
            ("collect",),
            CollectConfig,
            ["--env", "FetchPush-v4", "--out", "o", "--episodes", "3"],
            dict(env_id="FetchPush-v4", out="o", episodes=3),
            {"no_progress"},
        ),
        (("train", "predictor"), TrainConfig, ["--dataset", "d", "--out", "o"], {}, {"dataset", "out", "no_progress"}),
        (
            ("train", "policy"),
            PolicyTrainConfig,
            ["--env", "FetchPush-v4", "--out", "o"],
            dict(env_id="FetchPush-v4", out="o"),
            {"no_progress"},
        ),
        (
            ("annotate",),
            (CreditConfig, DecisiveConfig),
            ["--dataset", "d", "--predictor", "p", "--strategy", "ca2", "--out", "o"],
            (dict(strategy="ca2"), {}),
            {"dataset", "predictor", "out", "no_progress"},
        ),
    ]


# the dests that name another field (by hand: a flag spelled unlike its field)
DEST_FIELD = {"dataset": "datasets", "no_hindsight": "hindsight", "no_clip_return": "clip_return"}


@pytest.mark.parametrize(
    "path, cls, required, given, run_options",
    configs(),
    ids=lambda v: " ".join(v) if isinstance(v, tuple) and all(isinstance(x, str) for x in v) else None,
)
def test_every_option_is_a_field_with_the_fields_default(path, cls, required, given, run_options):
    p = subparser(*path)
    args = p.parse_args(required)
    classes, givens = (cls, given) if isinstance(cls, tuple) else ((cls,), (given,))  # a command may read several
    for c, g in zip(classes, givens):
        assert config_from_args(c, args) == c(**g)  # every default the dataclass's
    every = [f for c in classes for f in dataclasses.fields(c)]
    defaults = {
        f.name: f.default if f.default is not dataclasses.MISSING else f.default_factory()
        for f in every
        if f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
    }
    names = " + ".join(c.__name__ for c in classes)
    for action in p._actions:
        if isinstance(action, argparse._HelpAction) or action.dest in run_options:
            continue
        name = DEST_FIELD.get(action.dest, action.dest)
        assert name in {f.name for f in every}, f"{action.option_strings}: no {names} field"
        if action.required:
            continue
        value = getattr(args, action.dest)
        expected = defaults[name]
        if action.dest.startswith("no_"):  # `--no-hindsight` sets hindsight False
            value = not value
        assert value == expected, f"{action.option_strings}: {value!r}, {names}.{name} = {expected!r}"


# the flags (and dests) of each command before they came from the dataclasses: scripts/, tests/,
# the docs and experiments call them
FLAGS = {
    ("collect",): {
        "--env": "env_id",
        "--zone": "zone",
        "--policy": "policy",
        "--episodes": "episodes",
        "--seed": "seed",
        "--out": "out",
        "--format": "format",
        "--workers": "workers",
        "--noise-std": "noise_std",
        "--random-eps": "random_eps",
        "--flush-every": "flush_every",
        "--no-progress": "no_progress",
    },
    ("train", "predictor"): {
        "--dataset": "dataset",
        "--out": "out",
        "--horizon": "horizon",
        "--epochs": "epochs",
        "--batch-size": "batch_size",
        "--lr": "lr",
        "--seed": "seed",
        "--no-hindsight": "no_hindsight",
        "--no-progress": "no_progress",
    },
    ("train", "policy"): {
        "--env": "env_id",
        "--zone": "zone",
        "--out": "out",
        "--dataset": "dataset",
        "--predictor": "predictor",
        "--ca": "ca",
        "--her": "her",
        "--epochs": "epochs",
        "--workers": "workers",
        "--mode": "mode",
        "--record": "record",
        "--seed": "seed",
        "--cycles": "cycles",
        "--batch-size": "batch_size",
        "--precision": "precision",
        "--rollout-procs": "rollout_procs",
        "--learner-threads": "learner_threads",
        "--distribution-length": "distribution_length",
        "--offset-length": "offset_length",
        "--min-nominations": "min_nominations",
        "--no-progress": "no_progress",
    },
    ("annotate",): {
        "--dataset": "dataset",
        "--predictor": "predictor",
        "--strategy": "strategy",
        "--distribution-length": "distribution_length",
        "--offset-length": "offset_length",
        "--min-nominations": "min_nominations",
        "--out": "out",
    },
}


@pytest.mark.parametrize("path", list(FLAGS), ids=" ".join)
def test_the_flags_and_dests_of_before_are_kept(path):
    dests = {s: a.dest for a in subparser(*path)._actions for s in a.option_strings}
    for flag, dest in FLAGS[path].items():
        assert dests.get(flag) == dest, flag


def test_values_map_to_the_config():
    from kaoffline.predictor.train import TrainConfig
    from kaoffline.rl.config import PolicyTrainConfig

    args = subparser("train", "policy").parse_args(
        [
            "--env",
            "FetchSlide-v4",
            "--out",
            "o",
            "--dataset",
            "a",
            "--dataset",
            "b",
            "--offset-length",
            "7",
            "--ca",
            "zone",
            "--noise-eps",
            "0.1",
        ]
    )
    cfg = config_from_args(PolicyTrainConfig, args)
    assert cfg.datasets == ["a", "b"] and cfg.offset_length == 7 and cfg.ca == "zone" and cfg.noise_eps == 0.1
    assert (
        config_from_args(
            PolicyTrainConfig,
            subparser("train", "policy").parse_args(
                ["--env", "FetchSlide-v4", "--out", "o", "--offset-length", "auto"]
            ),
        ).offset_length
        is None
    )
    tcfg = config_from_args(
        TrainConfig, subparser("train", "predictor").parse_args(["--dataset", "d", "--out", "o", "--no-hindsight"])
    )
    assert tcfg.hindsight is False


def _has_default(action) -> bool:
    return not (action.required or action.nargs == 0 or action.default in (None, argparse.SUPPRESS, [], ""))


@pytest.mark.parametrize(
    "path, parser", list(all_subcommands()), ids=lambda v: " ".join(v) if isinstance(v, tuple) else ""
)
def test_help_shows_every_default(path, parser):
    text = parser.format_help()
    for action in parser._actions:
        if not _has_default(action):
            continue
        formatter = parser._get_formatter()
        formatter.add_argument(action)
        one = formatter.format_help()
        shown = f"(default: {action.default})"
        assert shown in " ".join(one.split()), f"ka {' '.join(path)} {action.option_strings}: {one}"
        assert shown in " ".join(text.split())


def test_defaults_are_shown_by_value():
    text = " ".join(subparser("train", "policy").format_help().split())
    for shown in (
        "--epochs EPOCHS epochs to train",
        "(default: 50)",
        "(default: auto)",
        "(default: 1000000)",
        "(default: none)",
    ):
        assert shown in text, shown


def test_each_train_command_has_its_own_description():
    train = subparser("train").format_help()
    assert "predictor" in train and "policy" in train and "later" not in train
    predictor, policy = subparser("train", "predictor").format_help(), subparser("train", "policy").format_help()
    assert "rewards-prediction model" in predictor and "DDPG" not in predictor and "Algorithm 1" not in predictor
    assert "DDPG+HER" in policy and "Brier" not in policy and "loss.png" not in policy


def test_the_helper_on_a_dataclass_of_every_kind():
    from kaoffline.settings import HelpFormatter, SettingsError, add_dataclass_arguments, check_fields, setting

    @dataclasses.dataclass
    class Toy:
        name: str = setting(help="required: no default")
        count: int = setting(3, "a count", min=1)
        rate: float = setting(0.5, "a rate", min=0, max=1)
        tags: list[str] = setting(help="repeatable", default_factory=list)
        limit: int | None = setting(None, "a limit or none", none="auto", min=1)
        path: str | None = setting(None, "a path")
        fast: bool = setting(False, "go fast")
        safe: bool = setting(True, "turn safety off")
        mode: str = setting("a", "a mode", choices=lambda: ("a", "b"))
        hidden: int = setting(0, "not an option", cli=False)

    p = argparse.ArgumentParser(formatter_class=HelpFormatter)
    assert add_dataclass_arguments(p, Toy) == ["name", "count", "rate", "tags", "limit", "path", "fast", "safe", "mode"]
    assert {s for a in p._actions for s in a.option_strings} == {
        "-h",
        "--help",
        "--name",
        "--count",
        "--rate",
        "--tags",
        "--limit",
        "--path",
        "--fast",
        "--no-safe",
        "--mode",
    }
    assert config_from_args(Toy, p.parse_args(["--name", "x"])) == Toy(name="x")
    argv = [
        "--name",
        "x",
        "--tags",
        "a",
        "--tags",
        "b",
        "--limit",
        "4",
        "--fast",
        "--no-safe",
        "--mode",
        "b",
        "--rate",
        "0.25",
    ]
    assert config_from_args(Toy, p.parse_args(argv)) == Toy(
        name="x", tags=["a", "b"], limit=4, fast=True, safe=False, mode="b", rate=0.25
    )
    assert config_from_args(Toy, p.parse_args(["--name", "x"]), hidden=7).hidden == 7
    text = " ".join(p.format_help().split())
    for shown in (
        "a count (default: 3)",
        "a rate (default: 0.5)",
        "a limit or none (default: auto)",
        "a mode (default: a)",
        "--mode {a,b}",
        "go fast --no-safe turn safety off --mode",
    ):
        assert shown in text, shown
    assert "required: no default --count" in text and "a path --fast" in text  # no default to show
    check_fields(Toy(name="x"))
    for kw, message in [
        ({"count": 0}, "--count 0: expected a positive whole number"),
        ({"count": 1.5}, "--count 1.5: expected a positive whole number"),
        ({"rate": 2.0}, "--rate 2.0: expected a number from 0 to 1"),
        ({"limit": 0}, "--limit 0: expected auto or a positive whole number"),
        ({"mode": "c"}, "--mode c: expected one of a, b"),
    ]:
        with pytest.raises(SettingsError) as e:
            check_fields(Toy(name="x", **kw))
        assert str(e.value) == message
