"""Fuzz the readers: damage one input file, run every command that reads it, in this process.

The inputs are made once (module fixture), with `ka` itself: a 4-episode FetchPush-v4 dataset
annotated with a 1-epoch predictor (`ann`, `pred`), a 1-epoch policy run (`run`), an evaluation
(`ev`) and an MCAP recording (`rec.mcap`), and every command's undamaged output. Each example
copies them to a fresh folder, does one damage to one file (truncate to k bytes, flip one byte,
delete, type-swap one JSON value, replace a binary file by junk or by another file of its kind)
and runs the commands that read that file, with the same relative paths as the undamaged run, so
paths written into outputs are equal. Every run must:

- exit 0 with an output (and stdout) identical to the undamaged run's: the damage was in
  something the command does not use; or exit 2 with exactly one line on stderr;
- never raise (a traceback), never change its input (hidden files included), and on exit 2
  leave nothing where its output goes (no folder, no `.tmp`/`.lock`/`.annotating` siblings).

Three outcomes of exit 0 with another output are allowed, each decided here without kaoffline:
- a byte flip or truncation that leaves a well-formed file of other content, as the format's
  reference reader decodes it (json, csv, pyarrow, safetensors, numpy, mcap with its chunk CRCs
  checked): a different valid input. Our parquet files, safetensors and MCAP metadata records carry
  no checksums, so a flipped value there reads as another value; no reader can tell it apart.
- a deleted file that a valid input may lack (OPTIONAL): another valid input.
- a type-swapped JSON value that the command carries into its output as it is (provenance copied
  into an annotated dataset or an MCAP metadata record): the output differs from the undamaged one
  exactly by the same swap at the same place.
Compared outputs leave out what depends on the clock only (`wall_time_s` in progress.csv, the
`wall` / `wall_time_s` entries of the trainer state) and the sha256 of the source dataset's and the
predictor's files that an annotated dataset records (in meta/kaoffline.json and on its card): any
damage changes those. Plots (*.png) are only written, never read, so they are not damaged.

`-m slow` runs many more examples.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import re
import shutil
import tempfile
import traceback
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pytest
from conftest import tree_bytes
from hypothesis import HealthCheck, Phase, event, example, given, settings
from hypothesis import strategies as st

ENV = "FetchPush-v4"
POLICY = [
    "--env",
    ENV,
    "--dataset",
    "ann",
    "--predictor",
    "pred",
    "--ca",
    "ca1",
    "--her",
    "final",
    "--epochs",
    "1",
    "--cycles",
    "1",
    "--test-episodes",
    "1",
    "--batches",
    "2",
    "--batch-size",
    "16",
    "--episodes-per-worker",
    "1",
    "--buffer-size",
    "2000",
    "--rollout-procs",
    "1",
    "--no-progress",
]
# name: (argv, output under out/ or None for `ka info`, which writes nothing)
COMMANDS = {
    "annotate": (
        ["annotate", "--dataset", "ann", "--predictor", "pred", "--strategy", "ca1", "--out", "out/ann"],
        "ann",
    ),
    "annotate-mcap": (
        ["annotate", "--dataset", "rec.mcap", "--predictor", "pred", "--strategy", "ca1", "--out", "out/ann-mcap"],
        "ann-mcap",
    ),
    "train": (["train", "policy", "--out", "out/run", *POLICY], "run"),
    "eval": (["eval", "--policy", "run", "--env", ENV, "--episodes", "2", "--out", "out/ev", "--no-progress"], "ev"),
    "to-mcap": (["convert", "ann", "out/rec.mcap"], "rec.mcap"),
    "from-mcap": (["convert", "rec.mcap", "out/back"], "back"),
    **{f"info-{x}": (["info", x], None) for x in ("ann", "pred", "run", "ev", "rec.mcap")},
}
# the commands that read each input
READERS = {
    "ann": ["annotate", "train", "to-mcap", "info-ann"],
    "pred": ["annotate", "train", "info-pred"],
    "run": ["eval", "info-run"],
    "rec.mcap": ["from-mcap", "annotate-mcap", "info-rec.mcap"],
    "ev": ["info-ev"],
}
FILES = [
    "ann/README.md",
    "ann/meta/info.json",
    "ann/meta/stats.json",
    "ann/meta/kaoffline.json",
    "ann/meta/tasks.parquet",
    "ann/meta/episodes/chunk-000/file-000.parquet",
    "ann/data/chunk-000/file-000.parquet",
    "pred/config.json",
    "pred/metrics.json",
    "pred/model.safetensors",
    "run/config.json",
    "run/progress.csv",
    "run/cpus.json",
    "run/checkpoints/best/config.json",
    "run/checkpoints/best/policy.safetensors",
    "run/checkpoints/last/config.json",
    "run/checkpoints/last/policy.safetensors",
    "run/checkpoints/last/trainer.json",
    "run/checkpoints/last/trainer.safetensors",
    "run/checkpoints/replay/0000000000-0000000005.npz",
    "rec.mcap",
    "ev/eval.json",
    "ev/episodes.npz",
]
BINARY = (".parquet", ".safetensors", ".npz", ".mcap")
# files a valid input may lack, so that deleting one leaves a different valid input: progress.csv (a run
# killed between its checkpoint and progress.csv has none yet), a predictor's metrics.json (`save_predictor`
# writes none), a run's cpus.json (a run older than it has none; `ka info` says so), a dataset's
# meta/kaoffline.json (LeRobot's dataset tools drop it; info.json carries what kaoffline needs)
OPTIONAL = ("run/progress.csv", "run/cpus.json", "pred/metrics.json", "ann/meta/kaoffline.json")
# type swaps: a value of another JSON type (for a float, an integer is no other type: both are numbers)
REPLACEMENTS = ["x", 7, 0.5, None, True, [], {}, [1, "x"]]


class Damage(NamedTuple):
    file: str  # one of FILES
    kind: str  # truncate | flip | delete | swap | replace
    where: float | tuple  # [0, 1): the byte (truncate, flip) or the JSON value (swap) as a fraction; or a value's path
    pick: int  # 1..255: the XOR mask of a flip, the replacement of a swap or replace (an index)


def _json_kind(v) -> str:
    return {bool: "bool", type(None): "null", int: "int", float: "float", str: "str", list: "list", dict: "dict"}[
        type(v)
    ]


def _swaps_for(old) -> list:
    same = {"int", "float"} if isinstance(old, float) else {_json_kind(old)}
    return [v for v in REPLACEMENTS if _json_kind(v) not in same]


def json_nodes(obj, path=()):
    """(path, value) of every value below the root, depth first."""
    items = obj.items() if isinstance(obj, dict) else enumerate(obj) if isinstance(obj, list) else ()
    for k, v in items:
        yield (*path, k), v
        yield from json_nodes(v, (*path, k))


def _at(obj, path):
    for k in path:
        obj = obj[k]
    return obj


def replaced(obj, path, old, new):
    """A copy of `obj` with the value at `path` (which must be `old`, of its JSON type) replaced by `new`;
    `obj` itself where the value is not there."""
    try:
        parent, last = _at(obj, path[:-1]), path[-1]
        here = parent[last]
    except (KeyError, IndexError, TypeError):
        return obj
    if _json_kind(here) != _json_kind(old) or here != old:
        return obj
    out = json.loads(json.dumps(obj))
    _at(out, path[:-1])[last] = new
    return out


def spares_of(suffix: str, spares: Path, inputs: Path, exclude: str) -> list[bytes]:
    """What a binary file may be replaced by: junk, junk behind the format's magic, another file of its kind."""
    magic = {
        ".parquet": b"PAR1",
        ".mcap": b"\x89MCAP0\r\n",
        ".npz": b"PK\x03\x04",
        ".safetensors": b"\x08\x00\x00\x00\x00\x00\x00\x00{}",
    }
    junk = [b"junk" * 300, magic[suffix] + b"junk" * 300 + (b"PAR1" if suffix == ".parquet" else b"")]
    others = [p for root in (spares, inputs) for p in sorted(root.rglob(f"*{suffix}")) if p != inputs / exclude]
    return junk + [p.read_bytes() for p in others]


def apply(root: Path, d: Damage, spares: Path) -> tuple | None:
    """Damage `root / d.file`; for a swap, (path, old value, new value)."""
    p = root / d.file
    data = p.read_bytes()
    if d.kind == "truncate":
        p.write_bytes(data[: int(d.where * len(data))])
    elif d.kind == "flip":
        i = int(d.where * len(data))
        p.write_bytes(data[:i] + bytes([data[i] ^ d.pick]) + data[i + 1 :])
    elif d.kind == "delete":
        p.unlink()
    elif d.kind == "swap":
        obj = json.loads(data)
        nodes = list(json_nodes(obj))
        path, old = (d.where, _at(obj, d.where)) if isinstance(d.where, tuple) else nodes[int(d.where * len(nodes))]
        choices = _swaps_for(old)
        new = choices[d.pick % len(choices)]
        p.write_text(json.dumps(replaced(obj, path, old, new), indent=2) + "\n")
        return path, old, new
    elif d.kind == "replace":
        candidates = spares_of(p.suffix, spares, root, d.file)
        p.write_bytes(candidates[d.pick % len(candidates)])
    return None


@st.composite
def damages(draw) -> Damage:
    group = draw(st.sampled_from(list(READERS)))  # each input as often, whatever its number of files
    file = draw(st.sampled_from([f for f in FILES if f.split("/")[0] == group]))
    kinds = (
        ["truncate", "flip", "delete"]
        + (["swap"] if file.endswith(".json") else [])
        + (["replace"] if file.endswith(BINARY) else [])
    )
    return Damage(
        file, draw(st.sampled_from(kinds)), draw(st.floats(0, 1, exclude_max=True)), draw(st.integers(1, 255))
    )


# -- what a file holds, read by the format's own reader (never by kaoffline) -----------------------
def decoded(path: Path):
    """The content of a well-formed file, or None where it is not well-formed (or has no reader here)."""
    try:
        if path.suffix == ".json":
            return json.loads(path.read_text())
        if path.suffix == ".csv":
            text = path.read_text()
            rows = list(csv.reader(io.StringIO(text)))
            return rows if text.endswith("\n") and rows and all(len(r) == len(rows[0]) for r in rows) else None
        if path.suffix == ".parquet":
            import pyarrow.parquet as pq

            t = pq.read_table(path)
            return t.schema.to_string(show_schema_metadata=True), t.to_pylist()
        if path.suffix == ".safetensors":
            from safetensors import safe_open

            with safe_open(str(path), framework="np") as f:
                tensors = {k: f.get_tensor(k) for k in f.keys()}
                return f.metadata(), {k: (str(v.dtype), v.shape, v.tobytes()) for k, v in tensors.items()}
        if path.suffix == ".npz":
            with np.load(path, allow_pickle=False) as z:
                return {k: (str(z[k].dtype), z[k].shape, z[k].tobytes()) for k in z.files}
        if path.suffix == ".mcap":
            return mcap_content(path)
    except Exception:
        return None
    return None


def mcap_content(path: Path) -> list:
    """The data section of an MCAP file (schemas, channels, messages, metadata), its chunk CRCs checked;
    the summary section is an index of it."""
    from mcap.records import Channel, DataEnd, Header, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    out = []
    with open(path, "rb") as f:
        for r in StreamReader(f, validate_crcs=True).records:
            if isinstance(r, DataEnd):
                return out
            if isinstance(r, Metadata) and r.name == "kaoffline":
                out.append(("kaoffline", {k: json.loads(v) for k, v in r.metadata.items()}))
            elif isinstance(r, (Header, Schema, Channel, Message, Metadata)):
                out.append(repr(r))
    raise ValueError("no DataEnd record")


# -- outputs, compared ------------------------------------------------------------------------------
def _no_wall(x):
    if isinstance(x, list):
        if len(x) == 2 and x[0] in ("wall", "wall_time_s"):
            return [x[0], None]
        return [_no_wall(v) for v in x]
    if isinstance(x, dict):
        return {k: None if k in ("wall", "wall_time_s") else _no_wall(v) for k, v in x.items()}
    return x


def output_files(root: Path) -> dict[str, bytes]:
    """An output's files by relative path (a file output: its name), clock-only values blanked."""
    files = {root.name: root.read_bytes()} if root.is_file() else tree_bytes(root)
    for name, data in files.items():
        if name.endswith("progress.csv"):
            rows = list(csv.DictReader(io.StringIO(data.decode())))
            files[name] = json.dumps([{**r, "wall_time_s": None} for r in rows]).encode()
        elif name.endswith("trainer.json"):
            files[name] = json.dumps(_no_wall(json.loads(data))).encode()
        elif name == "meta/kaoffline.json":
            meta = json.loads(data)
            for where, key in (("source", "fingerprint"), ("predictor", "sha256")):
                entry = meta.get("annotation", {}).get(where) if isinstance(meta.get("annotation"), dict) else None
                if isinstance(entry, dict) and key in entry:
                    entry[key] = None
            files[name] = json.dumps(meta, indent=2).encode()
        elif name == "README.md":  # the card shows the two sha256 prefixes
            files[name] = re.sub(rb"`[0-9a-f]{16}\.\.\.`", b"`sha256`", data)
    return files


def normal_stdout(text: str) -> str:
    return re.sub(r"\b\d+ s\b", "N s", text)  # `ka train policy`'s epoch line shows its wall time


def carries_swap(name: str, got: bytes, want: bytes, swap: tuple) -> bool:
    """`got` is the undamaged output `want` with the same swap at the same place: a JSON file, or an
    MCAP file whose provenance metadata record holds it."""
    path, old, new = swap
    if name.endswith(".json"):
        return json.loads(got) == replaced(json.loads(want), path, old, new)
    if name.endswith(".mcap"):
        with tempfile.TemporaryDirectory() as tmp:
            (Path(tmp) / "a.mcap").write_bytes(got)
            (Path(tmp) / "b.mcap").write_bytes(want)
            a, b = mcap_content(Path(tmp) / "a.mcap"), mcap_content(Path(tmp) / "b.mcap")
        b = [(r[0], replaced(r[1], path, old, new)) if isinstance(r, tuple) else r for r in b]
        return a == b
    return False


class _Captured:
    """stdout and stderr of the commands run in the module fixture (capfd is per test)."""

    def __init__(self):
        self.out, self.err = io.StringIO(), io.StringIO()

    def readouterr(self) -> tuple[str, str]:
        out, err = self.out.getvalue(), self.err.getvalue()
        self.out.seek(0), self.out.truncate(), self.err.seek(0), self.err.truncate()
        return out, err


def run_ka(argv: list[str], capfd=None) -> tuple[int, str, str]:
    """`ka ARGV` in this process: (exit status, stdout, stderr); an exception escaping it fails the test."""
    from kaoffline.cli.main import main

    cap = capfd or _Captured()
    cap.readouterr()
    with contextlib.ExitStack() as stack:
        if capfd is None:
            stack.enter_context(contextlib.redirect_stdout(cap.out))
            stack.enter_context(contextlib.redirect_stderr(cap.err))
        try:
            rc = main(list(argv))
        except BaseException as e:  # an escaping exception is a traceback on the command line
            out, err = cap.readouterr()
            pytest.fail(f"ka {' '.join(argv)} raised {type(e).__name__}: {e}\n{traceback.format_exc()}\n{err[-2000:]}")
    out, err = cap.readouterr()
    return rc, out, err


def snapshot(root: Path) -> tuple[list[str], dict[str, bytes]]:
    """Every path under `root` but out/ (folders and hidden files too), and the files' bytes."""
    paths = sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.relative_to(root).parts[0] != "out")
    return paths, {k: v for k, v in tree_bytes(root).items() if not k.startswith("out/")}


def foreign_mcap(path: Path) -> None:
    """A valid MCAP file of one JSON message on another topic than kaoffline's."""
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        schema = w.register_schema("Other", "jsonschema", b'{"type": "object"}')
        channel = w.register_channel("/other", "json", schema)
        w.add_message(channel, log_time=0, publish_time=0, data=b'{"a": 1}')
        w.finish()


# -- what a refusal must name ----------------------------------------------------------------------
# `ka info` tells an input's kind by the files it holds; without one of these, the folder is no kind it
# knows, and the line names the folder (kaoffline/evaluate/info.py: kind_of)
KIND_FILES = ("ann/meta/info.json", "pred/config.json", "pred/model.safetensors", "ev/eval.json")
NOT_A_KIND = "not a kaoffline dataset, MCAP recording, run directory, predictor or eval output"


def command_name(argv: list[str]) -> str:
    return " ".join(argv[:2] if argv[0] == "train" else argv[:1])  # `ka train policy`, `ka annotate`, ...


def _standalone(token: str, line: str) -> bool:
    """`token` appears in `line` as a path of its own, not as the tail of a longer path."""
    return re.search(rf"(?<![\w/.-]){re.escape(token)}(?![\w/-])", line) is not None


def _changed_json_values(damaged: Path, undamaged: Path) -> list:
    """The values of the damaged JSON file that differ from the undamaged file's at the same place."""
    try:
        new, old = json.loads(damaged.read_text()), json.loads(undamaged.read_text())
    except (OSError, ValueError):
        return []
    before = dict(json_nodes(old))
    return [v for path, v in json_nodes(new) if not isinstance(v, (dict, list)) and before.get(path, object()) != v]


def names_the_damage(d: Damage, argv: list[str], line: str, root: Path, src: Path) -> bool:
    """The refusal's one line names the damaged file: its path; or, inside the line naming its input
    (`ann/...`), its path within that input (`meta/info.json`, or `info.json`: a data file refused for
    not matching the info.json that describes it); or for a deletion, a folder it was in below the
    input's own (`ann/data` for ann/data/chunk-000/file-000.parquet). Two refusals name another
    file, each checked here to what the damage made:
    - `ka info` on an input without a file its kind is told by: the input folder, as no known kind;
    - a check of one input against another: the train run refuses a predictor whose model.safetensors
      is not the one the dataset was annotated by, naming the damaged file's sha256; annotate refuses
      a dataset whose provenance (meta/kaoffline.json) names another env than the predictor's, naming
      the dataset and the damaged value."""
    top, _, inner = d.file.partition("/")
    if _standalone(d.file, line):
        return True
    parts = inner.split("/") if inner else []
    first = line.split(": error: ", 1)[1].split(":")[0].split("/")[0]  # the input the line starts with
    if first == top or f" {top}/" in line:
        if any(_standalone("/".join(parts[i:]), line) for i in range(len(parts))):
            return True
    if d.kind == "delete":
        # a folder it was in, below the input's own (the readers look for data/chunk-*/file-*.parquet)
        whole = d.file.split("/")
        if any(_standalone("/".join(whole[:i]), line) for i in range(2, len(whole))):
            return True
        if argv[0] == "info" and d.file in KIND_FILES:
            return line == f"ka info: error: {top}: {NOT_A_KIND}"
        return False
    if d.file == "pred/model.safetensors" and argv[0] == "train":
        sha = hashlib.sha256((root / d.file).read_bytes()).hexdigest()
        return "annotation.predictor.sha256" in line and f"--predictor has {json.dumps(sha)}" in line
    if d.file == "ann/meta/kaoffline.json" and argv[0] == "annotate" and "was collected in" in line:
        values = _changed_json_values(root / d.file, src / d.file)
        return f" {top} was collected in " in line and any(repr(v) in line for v in values if isinstance(v, str))
    return False


# -- the inputs -------------------------------------------------------------------------------------
class Inputs(NamedTuple):
    src: Path  # the undamaged inputs
    spares: Path  # files that replace the inputs' own: another dataset, an MCAP file of something else
    want: dict  # {command: (stdout, output files)} of the undamaged runs

    def __repr__(self) -> str:  # hypothesis shows the arguments of a failing example
        return f"Inputs({self.src})"


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """The inputs, made by `ka` itself, and the undamaged runs of every command on them."""
    root = tmp_path_factory.mktemp("fuzz")
    src, spares, ref = root / "in", root / "spares", root / "ref"
    src.mkdir()
    spares.mkdir()
    with contextlib.chdir(src):
        for argv in (
            [
                "collect",
                "--env",
                ENV,
                "--policy",
                "scripted",
                "--episodes",
                "4",
                "--seed",
                "0",
                "--out",
                "ds",
                "--no-progress",
            ],
            ["train", "predictor", "--dataset", "ds", "--out", "pred", "--epochs", "1", "--no-progress"],
            ["annotate", "--dataset", "ds", "--predictor", "pred", "--strategy", "ca1", "--out", "ann"],
            ["train", "policy", "--out", "run", *POLICY],
            ["eval", "--policy", "run", "--env", ENV, "--episodes", "2", "--out", "ev", "--no-progress"],
            ["convert", "ann", "rec.mcap"],
        ):
            rc, out, err = run_ka(argv)
            assert rc == 0, err
    # another dataset's files (the collected one: no annotation columns) replace some of the inputs', and
    # an MCAP file that is not a kaoffline recording (another recording would be a valid input)
    shutil.move(src / "ds", spares / "ds")
    foreign_mcap(spares / "foreign.mcap")
    for png in src.rglob("*.png"):
        png.unlink()  # plots are only written
    assert sorted(k for k in tree_bytes(src)) == sorted(FILES)
    shutil.copytree(src, ref)
    (ref / "out").mkdir()
    want = {}
    with contextlib.chdir(ref):
        for name, (argv, output) in COMMANDS.items():
            rc, out, err = run_ka(argv)
            assert rc == 0, f"{name}: {err}"
            want[name] = (normal_stdout(out), output_files(ref / "out" / output) if output else None)
    return Inputs(src, spares, want)


# -- the property -----------------------------------------------------------------------------------
def check(inputs, capfd, d: Damage) -> list[str]:
    """Damage a copy of the inputs with `d`, run the commands that read the damaged file, check each
    run; what each did ("annotate: exit 2", ...)."""
    src, spares, want = inputs
    with tempfile.TemporaryDirectory(prefix="ka-fuzz-") as tmp:
        root = Path(tmp)
        for name in ("ann", "pred", "run", "ev"):
            shutil.copytree(src / name, root / name)
        shutil.copy(src / "rec.mcap", root / "rec.mcap")
        (root / "out").mkdir()
        swap = apply(root, d, spares)
        content = decoded(root / d.file) if d.kind in ("flip", "truncate") else None
        other_content = (content is not None and content != decoded(src / d.file)) or (
            d.kind == "delete" and d.file in OPTIONAL
        )
        before = snapshot(root)
        outcomes = []
        group = d.file.split("/")[0]
        for name in READERS[group]:
            argv, output = COMMANDS[name]
            what = f"{d}{f' (swap {swap})' if swap else ''} -> ka {' '.join(argv)}"
            with contextlib.chdir(root):
                rc, out, err = run_ka(argv, capfd)
            assert "Traceback" not in err, f"{what}:\n{err}"
            assert snapshot(root) == before, f"{what}: changed its input"
            left = sorted(p.name for p in (root / "out").iterdir())
            outcomes.append(f"{name}: exit {rc}{' (another valid input)' if other_content else ''}")
            if rc == 2:
                lines = [line for line in err.splitlines() if line.strip()]
                assert len(lines) == 1, f"{what}: {len(lines)} lines on stderr:\n{err}"
                assert lines[0].startswith(f"ka {command_name(argv)}: error: "), f"{what}: {lines[0]}"
                assert names_the_damage(d, argv, lines[0], root, src), (
                    f"{what}: the line does not name {d.file}: {lines[0]}"
                )
                assert left == [], f"{what}: exit 2 left {left}"
                continue
            assert rc == 0, f"{what}: exit {rc}\n{err}"
            assert left == ([output] if output else []), f"{what}: left {left}"
            want_out, want_files = want[name]
            got_files = output_files(root / "out" / output) if output else None
            if other_content:  # a different valid input: any output, as long as it is whole
                pass
            elif normal_stdout(out) != want_out:
                pytest.fail(f"{what}: exit 0 with another stdout:\n{out}\n--- undamaged:\n{want_out}")
            elif got_files != want_files:  # only where the damage is carried as it is
                differ = sorted(k for k in set(got_files) | set(want_files) if got_files.get(k) != want_files.get(k))
                carried = (
                    swap is not None
                    and set(got_files) == set(want_files)
                    and all(carries_swap(k, got_files[k], want_files[k], swap) for k in differ)
                )
                assert carried, f"{what}: exit 0 with other output files {differ}"
            if output:
                p = root / "out" / output
                shutil.rmtree(p) if p.is_dir() else p.unlink()
    return outcomes


# no shrinking: an example runs several commands, and a failure names its damage whole; capfd is read
# afresh by each command, so its function scope is what an example needs
SETTINGS = dict(
    deadline=None,
    derandomize=True,
    database=None,
    phases=(Phase.explicit, Phase.generate),
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


# the damages that showed a bug (fixed), kept as examples; then hypothesis' own
FOUND = [
    Damage("run/checkpoints/best/policy.safetensors", "delete", 0.0, 1),  # eval took checkpoints/last instead
    Damage("run/progress.csv", "truncate", 0.3, 1),  # cut in its header: `ka info` showed no epochs
    Damage("run/config.json", "swap", ("workers",), 4),  # `ka info` showed workers []
    Damage("run/config.json", "delete", 0.0, 1),  # `ka info` showed a run of None
    Damage("ann/meta/kaoffline.json", "swap", ("distance_threshold",), 2),  # annotate's card: "threshold True m"
    # `ka info`: a traceback (a string formatted as a percentage)
    Damage("ann/meta/kaoffline.json", "swap", ("annotation", "summary", "orig", "key_action_accuracy", "accuracy"), 0),
    Damage("rec.mcap", "flip", 0.6, 1),  # a flipped byte in a chunk: convert wrote other values
    Damage("ann/meta/kaoffline.json", "delete", 0.0, 1),  # as LeRobot's merge leaves it: read from info.json
]


def found(test):
    for d in FOUND:
        test = example(d=d)(test)
    return test


@settings(max_examples=12, **SETTINGS)
@found
@given(d=damages())
def test_a_damaged_input_is_refused_in_one_line_or_unused(inputs, capfd, d):
    for outcome in check(inputs, capfd, d):
        event(outcome)  # --hypothesis-show-statistics: how often each command refused or used a damage


@pytest.mark.slow
@settings(max_examples=400, **SETTINGS)
@given(d=damages())
def test_a_damaged_input_is_refused_in_one_line_or_unused_many(inputs, capfd, d):
    for outcome in check(inputs, capfd, d):
        event(outcome)
