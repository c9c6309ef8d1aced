"""numpy <-> Arrow over the same bytes, without pandas.

pyarrow's convenience paths (`pa.array`, `pa.table(dict)`, `to_numpy`, `pq.read_table`) probe for
or import pandas on first use, which costs each process more than the write itself; collecting and
reading never need pandas.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

_NUMPY_TYPES = {
    pa.float32(): np.float32,
    pa.float64(): np.float64,
    pa.int64(): np.int64,
    pa.int32(): np.int32,
    pa.int16(): np.int16,
    pa.int8(): np.int8,
    pa.uint8(): np.uint8,
}


def is_list(t: pa.DataType) -> bool:
    """Fixed-size (our writer, LeRobot's `datasets` path) or variable-size (pandas' `to_parquet`,
    which LeRobot's merge writes data with) list type."""
    return pa.types.is_fixed_size_list(t) or pa.types.is_list(t) or pa.types.is_large_list(t)


def list_lengths(col: pa.Array) -> np.ndarray:
    """The length of each list of a variable-size list column."""
    return np.diff(to_numpy(col.offsets))


def to_arrow(values: np.ndarray) -> pa.Array:
    """A flat numeric or bool numpy array as an Arrow array over the same bytes."""
    values = np.ascontiguousarray(values).reshape(-1)
    if values.dtype == np.bool_:
        return pa.Array.from_buffers(
            pa.bool_(), len(values), [None, pa.py_buffer(np.packbits(values, bitorder="little"))]
        )
    return pa.Array.from_buffers(pa.from_numpy_dtype(values.dtype), len(values), [None, pa.py_buffer(values)])


def to_numpy(col: pa.Array | pa.ChunkedArray) -> np.ndarray:
    """A null-free numeric or bool Arrow column as a flat numpy array (lists flattened)."""
    if isinstance(col, pa.ChunkedArray):
        col = col.combine_chunks()
    if is_list(col.type):
        return to_numpy(col.flatten())
    if col.null_count or not (pa.types.is_boolean(col.type) or col.type in _NUMPY_TYPES):
        return col.to_numpy(zero_copy_only=False)
    if pa.types.is_boolean(col.type):
        bits = np.frombuffer(col.buffers()[1], np.uint8)
        return np.unpackbits(bits, count=col.offset + len(col), bitorder="little")[col.offset :].astype(bool)
    dtype = np.dtype(_NUMPY_TYPES[col.type])
    return np.frombuffer(col.buffers()[1], dtype, count=len(col), offset=col.offset * dtype.itemsize)


def strings(items: list[str]) -> pa.Array:
    """A list of str as an Arrow string array."""
    data = [x.encode() for x in items]
    offsets = np.concatenate([[0], np.cumsum([len(b) for b in data])]).astype(np.int32)
    return pa.Array.from_buffers(pa.string(), len(items), [None, pa.py_buffer(offsets), pa.py_buffer(b"".join(data))])


def table(columns: dict[str, pa.Array], metadata: dict[str, str] | None = None) -> pa.Table:
    """Named columns as a table (not pa.table(dict), which probes for a pandas DataFrame)."""
    t = pa.Table.from_arrays(list(columns.values()), names=list(columns))
    return t.replace_schema_metadata(metadata) if metadata else t


def feature_column(values: np.ndarray, spec: dict) -> pa.Array:
    """(N, *shape) values of a feature spec as its column: scalar for shape (1,), else fixed-size list."""
    flat = to_arrow(values.astype(np.dtype(spec["dtype"]), copy=False))
    if tuple(spec["shape"]) == (1,):
        return flat
    return pa.FixedSizeListArray.from_arrays(flat, int(np.prod(spec["shape"])))


def list_column(values: np.ndarray) -> pa.Array:
    """(E, D) -> list<element> column (the layout LeRobot's episode index uses)."""
    e, d = values.shape
    return pa.ListArray.from_arrays(to_arrow(np.arange(0, (e + 1) * d, d, dtype=np.int32)), to_arrow(values))


def read_parquet(path: Path, columns: list[str] | None = None) -> pa.Table:
    # not pq.read_table: that goes through pyarrow.dataset, whose import pulls in pandas
    return pq.ParquetFile(path).read(columns=columns)
