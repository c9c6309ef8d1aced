"""One source for settings: a config dataclass's fields are its command's options.

A field documents itself in its `metadata` (`setting(default, help, ...)` writes it, or
`dataclasses.field(metadata={...})`):

    help     one line; `--help` adds the default. A bool that defaults to True is the flag
             `--no-x` (dest `no_x`): its help says what the flag does
    flag     the option string when it is not `--field-name` (e.g. `--env` for `env_id`)
    dest     the argparse dest when it is not the field name
    choices  the allowed values: a tuple, or a function returning one (a registry, read when the
             parser is built and when the config is checked, so later registrations count)
    none     how the command line spells None (e.g. "auto")
    metavar  the option's placeholder in --help
    min/max  inclusive bounds; above: an exclusive lower bound
    cli      False: no option for this field

A bool field that defaults to False is a `--x` flag; a list field an append option (`--x A --x B`).
Choices and bounds are checked by `check_fields` on the config, not by argparse, so a library
caller gets the same one-line errors as the command line.

    add_dataclass_arguments(parser, PolicyTrainConfig)
    cfg = config_from_args(PolicyTrainConfig, parser.parse_args())
    check_fields(cfg, TrainError)

Nothing here imports torch: building the command line stays fast.
"""

from __future__ import annotations

import argparse
import dataclasses
import types
import typing
from typing import Any

from kaoffline.errors import KaError

MISSING = dataclasses.MISSING


class SettingsError(KaError, ValueError):
    """A setting out of its range or choices: one line naming the option, the value and what was expected."""


def setting(default: Any = MISSING, help: str = "", *, default_factory: Any = MISSING, **meta) -> Any:
    """A dataclass field carrying its command-line documentation (see the module docstring)."""
    return dataclasses.field(default=default, default_factory=default_factory, metadata={"help": help, **meta})


# -- reading a field ------------------------------------------------------------------------------
def field_default(f: dataclasses.Field) -> Any:
    if f.default is not MISSING:
        return f.default
    if f.default_factory is not MISSING:
        return f.default_factory()
    return MISSING


def _choices(meta) -> tuple | None:
    c = meta.get("choices")
    return tuple(c() if callable(c) else c) if c is not None else None


def _kind(hint) -> tuple[type, bool, bool]:
    """(element type, optional, is a list) of a field's type hint."""
    optional = False
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        optional = len(args) < len(typing.get_args(hint))
        if len(args) != 1:
            raise TypeError(f"{hint}: one type or one type | None per setting")
        hint = args[0]
    if typing.get_origin(hint) is list:
        return typing.get_args(hint)[0], optional, True
    return hint, optional, False


def flag_of(f: dataclasses.Field) -> str:
    """The option string of a field: metadata `flag`, `--no-x` for a bool that defaults to True, else `--x`."""
    if f.metadata.get("flag"):
        return f.metadata["flag"]
    dashed = f.name.replace("_", "-")
    return f"--no-{dashed}" if f.default is True else f"--{dashed}"


def dest_of(f: dataclasses.Field) -> str:
    if f.metadata.get("dest"):
        return f.metadata["dest"]
    return f"no_{f.name}" if f.default is True else f.name


def _shown(f: dataclasses.Field, value) -> str:
    return f.metadata.get("none", "None") if value is None else str(value)


# -- parser <- dataclass -----------------------------------------------------------------------------
class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """The description as written; every option that has a default says it (`(default: X)`).
    No default shown for flags, required options, None and empty lists: they have none to show."""

    def _get_help_string(self, action):
        help = action.help or ""
        if (
            "%(default)" in help
            or action.required
            or action.nargs == 0
            or action.default in (None, argparse.SUPPRESS, [], "")
        ):
            return help
        return f"{help} (default: %(default)s)"


def _none_or(spelling: str, inner: type):
    def convert(text: str):
        if text == spelling:
            return None
        try:
            return inner(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{text!r}: expected {spelling} or a {_TYPE_WORDS.get(inner, inner.__name__)}"
            ) from None

    convert.__name__ = f"{spelling} or {inner.__name__}"
    return convert


_TYPE_WORDS = {int: "whole number", float: "number", str: "text"}


def add_dataclass_arguments(
    parser: argparse.ArgumentParser, cls, *, exclude: tuple[str, ...] = (), overrides: dict[str, dict] | None = None
) -> list[str]:
    """One option per field of the dataclass `cls` (less `exclude` and `cli=False` fields); returns
    the fields added. `overrides[field]` may change `help`, `required` or `metavar` of the option
    (never its default, dest or type: the dataclass decides those)."""
    hints = typing.get_type_hints(cls)
    added = []
    for f in dataclasses.fields(cls):
        if f.name in exclude or f.metadata.get("cli", True) is False:
            continue
        extra = (overrides or {}).get(f.name, {})
        if set(extra) - {"help", "required", "metavar"}:
            raise TypeError(f"{cls.__name__}.{f.name}: an override may change help, required or metavar only")
        inner, optional, is_list = _kind(hints[f.name])
        default = field_default(f)
        kw: dict[str, Any] = {
            "dest": dest_of(f),
            "help": (extra.get("help") or f.metadata.get("help", "")).replace("%", "%%"),
        }
        if inner is bool and not is_list:
            kw["action"] = "store_true"
            kw["default"] = False
        else:
            spelling = f.metadata.get("none")
            kw["type"] = _none_or(spelling, inner) if optional and spelling else inner
            kw["default"] = spelling if (default is None and spelling) else default
            if is_list:
                kw["action"] = "append"
            choices = _choices(f.metadata)
            if choices:  # shown, not enforced here: the config's check gives the one-line message
                kw["metavar"] = "{" + ",".join(map(str, choices)) + "}"
            if "metavar" in extra or "metavar" in f.metadata:
                kw["metavar"] = extra.get("metavar") or f.metadata["metavar"]
            if default is MISSING or extra.get("required"):
                kw["required"] = True
                kw.pop("default")
        parser.add_argument(flag_of(f), **kw)
        added.append(f.name)
    return added


def config_from_args(cls, args: argparse.Namespace, **values):
    """`cls(...)` from the parsed options of `add_dataclass_arguments(parser, cls)`; `values` set
    fields the parser does not hold. Fields the parser lacks keep their defaults."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        dest = dest_of(f)
        if f.name in values or not hasattr(args, dest):
            continue
        value = getattr(args, dest)
        negated = hints[f.name] is bool and f.default is True  # `--no-x` sets no_x
        values[f.name] = (not value) if negated else value
    return cls(**values)


# -- checks ------------------------------------------------------------------------------------------
def check_fields(cfg, error: type[Exception] = SettingsError) -> None:
    """Every field's declared `choices` and bounds (`min`, `max` inclusive; `above` exclusive), in
    field order; the first problem is raised as `error` naming the option, the value and what was
    expected."""
    hints = typing.get_type_hints(type(cfg))
    for f in dataclasses.fields(cfg):
        value, meta = getattr(cfg, f.name), f.metadata
        if value is None and meta.get("none"):
            continue
        choices = _choices(meta)
        if choices is not None and value not in choices:
            raise error(f"{flag_of(f)} {_shown(f, value)}: expected one of {', '.join(map(str, choices))}")
        lo, hi, above = meta.get("min"), meta.get("max"), meta.get("above")
        if lo is None and hi is None and above is None:
            continue
        whole = _kind(hints[f.name])[0] is int
        ok = isinstance(value, int if whole else (int, float)) and not isinstance(value, bool)
        ok = ok and (lo is None or value >= lo) and (hi is None or value <= hi) and (above is None or value > above)
        if not ok:
            raise error(f"{flag_of(f)} {_shown(f, value)}: expected {_wanted(whole, lo, hi, above, meta.get('none'))}")


def _wanted(whole: bool, lo, hi, above, none: str | None) -> str:
    word = "a whole number" if whole else "a number"
    if whole and lo == 1 and hi is None:
        want = "a positive whole number"
    elif lo is not None and hi is not None:
        want = f"{word} from {lo} to {hi}"
    elif lo is not None:
        want = f"{word}, {lo} or more"
    elif above is not None:
        want = f"{word} above {above}"
    else:
        want = f"{word}, {hi} or less"
    return f"{none} or {want}" if none else want
