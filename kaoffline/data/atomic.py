"""Atomic file writes: write under a temporary name beside the target, then one rename.

A reader (or a crash) sees either the old file or the new one, never a half-written one. The
temporary names start with a dot and do not end in `.parquet`/`.json`, so LeRobot's globs never
pick them up.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq


def _tmp(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp")


def write_bytes_atomic(path: Path, data: bytes) -> None:
    tmp = _tmp(path)
    tmp.write_bytes(data)
    os.replace(tmp, path)


def write_json_atomic(path: Path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(path, (json.dumps(obj, indent=2, sort_keys=False) + "\n").encode())


def write_parquet_atomic(table: pa.Table, path: Path, row_group_sizes: list[int] | None = None) -> None:
    """`table` as snappy parquet at `path`, in row groups of `row_group_sizes` rows (default: one)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp(path)
    # no dictionary encoding: float columns never repeat, and trying costs more than the write
    writer = pq.ParquetWriter(str(tmp), table.schema, compression="snappy", use_dictionary=False)
    try:
        start = 0
        for size in row_group_sizes or [table.num_rows]:
            writer.write_table(table.slice(start, size))
            start += size
    finally:
        writer.close()
    os.replace(tmp, path)


def atomic_dir(final: Path, write, tag: str = "") -> None:
    """Write a folder as a whole: `write(tmp)` builds it beside, then it is swapped in. `final` is
    always whole: the new folder, or (during the swap) absent with the old one whole at `.old`.
    `tag` ends the two side names (e.g. a pid, where two processes may build the same folder)."""
    final = Path(final)
    tmp, old = final.with_name(f".{final.name}.tmp{tag}"), final.with_name(f".{final.name}.old{tag}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    write(tmp)
    if final.exists():
        shutil.rmtree(old, ignore_errors=True)
        final.rename(old)
    tmp.rename(final)
    shutil.rmtree(old, ignore_errors=True)
