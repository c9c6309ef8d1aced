"""The reading layer: every file kaoffline reads goes through these functions, which check it
before use, so a damaged or foreign file is one `DataError` line naming the file, the field and
what was expected (the CLI prints it and exits 2) instead of a library's traceback.

- JSON (`read_json`): valid JSON of the expected kind, with the required fields of their types;
- parquet (`open_parquet`, `read_parquet_table`): a readable parquet file with the expected columns
  and column types;
- safetensors (`read_safetensors`): a readable file holding exactly the expected tensors, their
  shapes and dtypes checked from the header before the data is loaded, finite where asked;
- values (`check_values`): the data contract's value ranges, on arrays already read.

The checks are vectorised numpy over what is read anyway: reading a dataset costs no per-row Python.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa

from kaoffline.data.schema import DataError

# what a JSON value is called in messages
_JSON_NAMES = {
    dict: "an object",
    list: "a list",
    str: "a string",
    int: "an integer",
    float: "a number",
    bool: "true or false",
    type(None): "null",
}


def one_line(text: object, limit: int = 160) -> str:
    """A library's error text as one short line (some span lines, some are long)."""
    s = " ".join(str(text).split())
    return s if len(s) <= limit else s[: limit - 3] + "..."


def read_plain_npz(
    path: Path, names, expected, error: type[DataError] = DataError, what: str = "array"
) -> dict[str, np.ndarray]:
    """The arrays `names` an .npz holds (a missing one is left out), never unpickled: an object
    array is `error` naming the file, the array and `expected(name)`; a file numpy cannot read,
    `error` naming the file."""
    import zipfile

    out, k = {}, None
    try:
        with np.load(path, allow_pickle=False) as z:  # never unpickle what is read from disk
            for k in names:
                if k in z.files:
                    out[k] = z[k]
    except ValueError as e:
        if k is not None and "allow_pickle" in str(e):
            raise error(
                f"{path}: {what} {k!r} is an object array (it would need unpickling), expected {expected(k)}"
            ) from None
        raise error(f"{path}: not a readable .npz of plain arrays ({one_line(e)})") from None
    except (OSError, KeyError, EOFError, zipfile.BadZipFile) as e:
        raise error(f"{path}: not a readable .npz of plain arrays ({type(e).__name__}: {one_line(e)})") from None
    return out


def _json_name(value) -> str:
    return _JSON_NAMES.get(type(value), type(value).__name__)


def _expected(types) -> str:
    types = types if isinstance(types, tuple) else (types,)
    if float in types:  # an int is a JSON number too
        types = tuple(t for t in types if t is not int)
    return " or ".join(_JSON_NAMES.get(t, t.__name__) for t in types)


def is_type(value, types) -> bool:
    """JSON type test: bool is not an int or a number, an int is a number."""
    types = types if isinstance(types, tuple) else (types,)
    if isinstance(value, bool):
        return bool in types
    if isinstance(value, int) and float in types:
        return True
    return isinstance(value, types)


def field(
    obj: dict, key: str, types, where, optional: bool = False, default=None, minimum=None, name: str | None = None
):
    """`obj[key]` after checking its JSON type (and `minimum`); `default` when optional and absent."""
    label = name or key
    if key not in obj:
        if optional:
            return default
        raise DataError(f"{where}: no field {label!r} (expected {_expected(types)})")
    value = obj[key]
    if not is_type(value, types):
        raise DataError(
            f"{where}: field {label!r} is {_json_name(value)} ({one_line(json.dumps(value), 60)}), "
            f"expected {_expected(types)}"
        )
    if minimum is not None and value < minimum:
        raise DataError(f"{where}: field {label!r} is {value}, expected at least {minimum}")
    return value


def read_json(
    path: Path, expect=dict, required: dict | None = None, optional: dict | None = None, missing: str = ""
) -> object:
    """Parse the JSON file `path`; it must be of type `expect`, hold every field of `required`
    ({name: type or tuple of types}) and the fields of `optional` that it holds of their types."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise DataError(f"{path}: not found" + (f" ({missing})" if missing else "")) from None
    except UnicodeDecodeError:
        raise DataError(f"{path}: not valid JSON (not UTF-8 text)") from None
    except OSError as e:
        raise DataError(f"{path}: cannot be read ({one_line(e.strerror or e)})") from None
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as e:
        raise DataError(f"{path}: not valid JSON ({e.msg} at line {e.lineno} column {e.colno})") from None
    if not is_type(obj, expect):
        raise DataError(f"{path}: holds {_json_name(obj)}, expected {_expected(expect)}")
    for key, types in (required or {}).items():
        field(obj, key, types, path)
    for key, types in (optional or {}).items():
        field(obj, key, types, path, optional=True)
    return obj


# -- parquet -------------------------------------------------------------------------------------
def open_parquet(path: Path):
    """A `pq.ParquetFile` whose footer (schema, row groups) was read, or a DataError."""
    import pyarrow.parquet as pq

    path = Path(path)
    try:
        return pq.ParquetFile(path)
    except FileNotFoundError:
        raise DataError(f"{path}: not found") from None
    except (pa.ArrowException, OSError, ValueError) as e:
        raise DataError(f"{path}: not a readable parquet file ({one_line(e)})") from None


def check_columns(path: Path, schema: pa.Schema, types: dict) -> None:
    """Each column of `types` is in `schema` with a type `types[name]` accepts: an Arrow type, or
    (test, description) with test(arrow type) -> bool."""
    for name, want in types.items():
        i = schema.get_field_index(name)
        if i < 0:
            raise DataError(f"{path}: no column {name!r} (expected {_type_text(want)})")
        got = schema.field(i).type
        ok = want(got) if callable(want) else got == want
        if not ok:
            raise DataError(f"{path}: column {name!r} is {got}, expected {_type_text(want)}")


def _type_text(want) -> str:
    return getattr(want, "description", None) or str(want)


def read_table(pf, path: Path, columns: list[str] | None = None) -> pa.Table:
    """The columns of an opened parquet file; damaged pages are a DataError."""
    try:
        return pf.read(columns=columns)
    except (pa.ArrowException, OSError, ValueError) as e:
        raise DataError(f"{path}: not a readable parquet file ({one_line(e)})") from None


def read_parquet_table(path: Path, columns: list[str] | None = None, types: dict | None = None) -> pa.Table:
    """A parquet file's table (`columns` of it), its schema checked against `types` first."""
    pf = open_parquet(path)
    if types:
        check_columns(path, pf.schema_arrow, types)
    return read_table(pf, path, columns)


class ArrowTypeTest:
    """A column type test with the text a message shows for it."""

    def __init__(self, test, description: str):
        self.test, self.description = test, description

    def __call__(self, t: pa.DataType) -> bool:
        return self.test(t)


INT_COLUMN = ArrowTypeTest(pa.types.is_integer, "an integer column")


def feature_type(spec: dict) -> ArrowTypeTest:
    """The column type a feature {dtype, shape} is stored as: a scalar of its dtype for shape (1,),
    else a list of its dtype (fixed-size as LeRobot writes it, or variable-size as pandas writes it:
    the lengths are checked on reading) of the feature's size."""
    value = pa.from_numpy_dtype(np.dtype(spec["dtype"]))
    size = int(np.prod(spec["shape"]))

    def test(t: pa.DataType) -> bool:
        if t == value:
            return size == 1
        if pa.types.is_fixed_size_list(t):
            return t.value_type == value and t.list_size == size
        if pa.types.is_list(t) or pa.types.is_large_list(t):
            return t.value_type == value
        return False

    what = str(value) if tuple(spec["shape"]) == (1,) else f"fixed_size_list<{value}>[{size}] or list<{value}>"
    return ArrowTypeTest(test, f"{what} (info.json: dtype {spec['dtype']}, shape {list(spec['shape'])})")


# -- safetensors ---------------------------------------------------------------------------------
_ST_DTYPES = {
    "F64": "float64",
    "F32": "float32",
    "F16": "float16",
    "BF16": "bfloat16",
    "I64": "int64",
    "U64": "uint64",
    "I32": "int32",
    "U32": "uint32",
    "I16": "int16",
    "U16": "uint16",
    "I8": "int8",
    "U8": "uint8",
    "BOOL": "bool",
}


def read_safetensors(
    path: Path, expected: dict[str, tuple[tuple, str]] | None = None, finite: bool = False, source: str = ""
) -> dict[str, np.ndarray]:
    """The tensors of a safetensors file as numpy arrays.

    `expected` = {name: (shape, numpy dtype name)}: the file must hold exactly these, checked from
    the header before any tensor is read (`source` says where the expectation comes from, for the
    message). `finite`: every float tensor must be free of NaN and inf."""
    from safetensors import safe_open

    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: not found")
    because = f" ({source})" if source else ""
    try:
        with safe_open(str(path), framework="np") as f:
            header = {
                k: (tuple(f.get_slice(k).get_shape()), _ST_DTYPES.get(f.get_slice(k).get_dtype(), "?"))
                for k in f.keys()
            }
            if expected is not None:
                for name, (shape, dtype) in expected.items():
                    if name not in header:
                        raise DataError(f"{path}: no tensor {name!r} (expected {dtype}{tuple(shape)}{because})")
                    if header[name] != (tuple(shape), dtype):
                        got_shape, got_dtype = header[name]
                        raise DataError(
                            f"{path}: tensor {name!r} is {got_dtype}{got_shape}, expected "
                            f"{dtype}{tuple(shape)}{because}"
                        )
                extra = sorted(set(header) - set(expected))
                if extra:
                    raise DataError(f"{path}: unexpected tensor {extra[0]!r}{because}")
            tensors = {k: f.get_tensor(k) for k in header}
    except DataError:
        raise
    except Exception as e:  # safetensors raises SafetensorError, OSError, TypeError (unknown dtypes) ...
        raise DataError(f"{path}: not a readable safetensors file ({one_line(e)})") from None
    if finite:
        for name, value in tensors.items():
            if value.dtype.kind == "f" and not all_finite(value):
                raise DataError(f"{path}: tensor {name!r} holds NaN or inf values, expected finite values")
    return tensors


# -- values --------------------------------------------------------------------------------------
def all_finite(values: np.ndarray) -> bool:
    """True when no value is NaN or inf."""
    return values.dtype.kind != "f" or bool(np.isfinite(values).all())


def _bad_rows(values: np.ndarray, rule: str) -> np.ndarray:
    flat = values.reshape(len(values), -1)
    if rule == "reward":
        return ((flat != 0) & (flat != -1)).any(axis=1)
    bad = ~np.isfinite(flat).all(axis=1)
    if rule == "unit":
        with np.errstate(invalid="ignore"):
            bad |= (np.abs(flat) > 1).any(axis=1)
    elif rule == "probability":
        with np.errstate(invalid="ignore"):
            bad |= ((flat < 0) | (flat > 1)).any(axis=1)
    return bad


def _fine(values: np.ndarray, rule: str) -> bool:
    """The fast whole-array test; `_bad_rows` finds the row when it fails. NaN fails every
    comparison and propagates through min/max, so the range tests also test finiteness."""
    if values.size == 0:
        return True
    if rule == "reward":
        return not _bad_rows(values, rule).any()
    if rule == "unit":
        return bool(np.abs(values).max() <= 1)
    if rule == "probability":
        return bool(values.min() >= 0 and values.max() <= 1)
    return all_finite(values)


# The data contract's values (README, "A frame is one transition"): observations finite, actions
# in Fetch's action box [-1, 1], the sparse reward -1 / 0, predicted rewards probabilities.
VALUE_RULES = {
    "observation.state": "finite",
    "observation.achieved_goal": "finite",
    "observation.desired_goal": "finite",
    "next.observation.state": "finite",
    "next.observation.achieved_goal": "finite",
    "action": "unit",
    "next.reward": "reward",
}
ANNOTATION_RULES = {"predicted_reward": "probability", "reward": "finite"}
_EXPECTED = {
    "finite": "finite values",
    "unit": "finite values in [-1, 1] (the Fetch action space)",
    "reward": "the two values -1 and 0 (the sparse reward)",
    "probability": "probabilities in [0, 1]",
}


def value_rule(key: str) -> str | None:
    if key in VALUE_RULES:
        return VALUE_RULES[key]
    parts = key.split(".")
    if len(parts) == 3 and parts[0] == "annotation":
        return ANNOTATION_RULES.get(parts[2])
    return None


def check_values(frames: dict[str, np.ndarray], where, locate=None) -> None:
    """Raise DataError where a contract field of `frames` (N, ...) breaks its value rule.

    `where`: the file named in the message; `locate(row) -> (file, "episode e, frame t")` names
    the file and the place of the first bad row instead."""
    for key, values in frames.items():
        rule = value_rule(key)
        if rule is None or values.dtype.kind not in "fiu" or _fine(values, rule):
            continue
        row = int(np.argmax(_bad_rows(values, rule)))
        flat = values.reshape(len(values), -1)[row]
        file, place = locate(row) if locate else (where, f"row {row}")
        if rule == "reward":
            what = f"holds {flat[(flat != 0) & (flat != -1)][0].item()!r}"
        elif not np.isfinite(flat).all():
            what = "holds NaN or inf values"
        else:
            what = f"holds {flat[np.argmax(np.abs(flat - 0.5 if rule == 'probability' else flat))].item()!r}"
        raise DataError(f"{file}: column {key!r} {what} ({place}); expected {_EXPECTED[rule]}")


# -- `ka eval --out` folders ---------------------------------------------------------------------
EVAL_FIELDS = {"n_episodes": int, "successes": int, "success_rate": (float, type(None)), "ci95": list}
EVAL_OPTIONAL = {"policy": str, "env_id": str, "zone": str, "seed": int, "zones": dict, "failure_final_distance": dict}
EVAL_ARRAYS = {"goal": ("f", 2), "success": ("b", 1), "final_distance": ("f", 1)}


def read_eval_summary(folder: Path) -> dict:
    """eval.json of a `ka eval --out` folder, checked: the counts, rate and interval, per-zone entries."""
    path = Path(folder) / "eval.json"
    if not path.is_file():
        raise DataError(f"{path}: no such file (expected a `ka eval --out` folder with eval.json and episodes.npz)")
    summary = read_json(path, dict, required=EVAL_FIELDS, optional=EVAL_OPTIONAL)
    n, k = summary["n_episodes"], summary["successes"]
    if not 0 <= k <= n:
        raise DataError(f"{path}: successes is {k} of n_episodes {n}, expected 0..{n}")
    if len(summary["ci95"]) != 2 or not all(is_type(v, float) for v in summary["ci95"]):
        raise DataError(f"{path}: field 'ci95' is {one_line(summary['ci95'], 60)}, expected [low, high]")
    for zone, entry in summary.get("zones", {}).items():
        label = f"zones.{zone}"
        if not isinstance(entry, dict):
            field({label: entry}, label, dict, path)
        field(entry, "n_episodes", int, path, name=f"{label}.n_episodes", minimum=0)
        field(entry, "success_rate", (float, type(None)), path, optional=True, name=f"{label}.success_rate")
    return summary


def read_eval_episodes(folder: Path, n_episodes: int | None = None) -> dict[str, np.ndarray]:
    """episodes.npz of a `ka eval --out` folder (never unpickled): goal (n, 3), success (n,),
    final_distance (n,), finite; n = eval.json's n_episodes when given."""
    npz = Path(folder) / "episodes.npz"
    if not npz.is_file():
        raise DataError(f"{npz}: no such file (expected a `ka eval --out` folder with eval.json and episodes.npz)")

    def expected(k: str) -> str:
        kind, ndim = EVAL_ARRAYS[k]
        return f"{'float' if kind == 'f' else 'bool'} with {ndim} dimension(s)"

    arrays = read_plain_npz(npz, EVAL_ARRAYS, expected)
    for k, (kind, ndim) in EVAL_ARRAYS.items():
        if k not in arrays:
            raise DataError(f"{npz}: no array {k!r} (expected goal (n, 3), success (n,), final_distance (n,))")
        if arrays[k].dtype.kind != kind or arrays[k].ndim != ndim:
            raise DataError(
                f"{npz}: array {k!r} is {arrays[k].dtype}{arrays[k].shape}, expected "
                f"{'float' if kind == 'f' else 'bool'} with {ndim} dimension(s)"
            )
    goal, success, dist = arrays["goal"], arrays["success"], arrays["final_distance"]
    n = len(success)
    if goal.shape != (n, 3) or dist.shape != (n,):
        raise DataError(
            f"{npz}: goal {goal.shape}, success {success.shape}, final_distance {dist.shape}; "
            f"expected ({n}, 3), ({n},), ({n},)"
        )
    for k in ("goal", "final_distance"):
        if not all_finite(arrays[k]):
            raise DataError(f"{npz}: array {k!r} holds NaN or inf values, expected finite values")
    if n_episodes is not None and n_episodes != n:
        raise DataError(f"{npz.parent / 'eval.json'}: n_episodes is {n_episodes}, but {npz.name} holds {n} episodes")
    return arrays
