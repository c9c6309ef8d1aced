"""A run's resumable state on disk, in formats whose loading cannot execute code.

- `trainer.safetensors` + `trainer.json`: every array of the trainer's state (networks, Adam
  moments, normalisers) in safetensors, and the rest (counters, rng state, history, Adam's
  settings) as JSON whose tree names each array by key. Loading builds only dicts, lists,
  tuples, numbers, strings and arrays: a shared run directory cannot run code on resume (a
  pickled state could).
- `checkpoints/replay/<first>-<stop>.npz`: the replay buffer in append-only chunks, one per
  epoch, holding the episodes stored with serial numbers first..stop-1. An epoch writes only its
  new episodes (a whole run's buffer is large: docs/training.md); the
  checkpoint names the chunks it commits, and a resume reads those alone. Loaded with
  `allow_pickle=False`.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import torch

from kaoffline.data.schema import DataError
from kaoffline.data.validate import read_plain_npz
from kaoffline.rl.buffer import UNKNOWN_KEY, EpisodeBuffer

STATE_ARRAYS, STATE_TREE = "trainer.safetensors", "trainer.json"
CHUNK_FIELDS = ("o", "ag", "g", "u", "r_orig", "r_final")  # fixed once stored; `future_keys` is saved whole


class CheckpointError(DataError):
    """A checkpoint that cannot be read back."""


# -- a state tree <-> (JSON tree, arrays) --------------------------------------------------------
def encode_tree(state, arrays: dict[str, np.ndarray], path: str = "") -> object:
    """A JSON-able tree of `state`; its tensors and arrays go into `arrays` under their path.
    Dicts keep int keys (Adam's state is keyed by parameter index) as [key, value] pairs."""
    if isinstance(state, torch.Tensor):
        arrays[path] = state.detach().cpu().numpy().copy()
        return {"tensor": path}
    if isinstance(state, np.ndarray):
        arrays[path] = np.ascontiguousarray(state)
        return {"array": path}
    if isinstance(state, dict):
        return {"dict": [[k, encode_tree(v, arrays, f"{path}/{k}")] for k, v in state.items()]}
    if isinstance(state, (list, tuple)):
        return {
            "tuple" if isinstance(state, tuple) else "list": [
                encode_tree(v, arrays, f"{path}/{i}") for i, v in enumerate(state)
            ]
        }
    if isinstance(state, (np.integer, np.floating, np.bool_)):
        return state.item()
    if state is None or isinstance(state, (bool, int, float, str)):
        return state
    raise TypeError(f"{path}: cannot store a {type(state).__name__} in a checkpoint")


def decode_tree(node, arrays: dict[str, np.ndarray], where: str):
    if isinstance(node, dict) and len(node) == 1:
        [(kind, value)] = node.items()
        if kind in ("tensor", "array"):
            if value not in arrays:
                raise CheckpointError(f"{where}: names the array {value!r}, which {STATE_ARRAYS} does not hold")
            return torch.from_numpy(arrays[value]) if kind == "tensor" else arrays[value]
        if kind == "dict":
            return {k: decode_tree(v, arrays, where) for k, v in value}
        if kind in ("list", "tuple"):
            items = [decode_tree(v, arrays, where) for v in value]
            return tuple(items) if kind == "tuple" else items
        raise CheckpointError(f"{where}: unexpected entry {json.dumps(node)[:80]}")
    if node is None or isinstance(node, (bool, int, float, str)):
        return node
    raise CheckpointError(f"{where}: unexpected entry {json.dumps(node)[:80]}")


def save_state(folder: Path, state: dict) -> None:
    from safetensors.numpy import save_file

    arrays: dict[str, np.ndarray] = {}
    tree = encode_tree(state, arrays)
    save_file(arrays, str(folder / STATE_ARRAYS))
    (folder / STATE_TREE).write_text(json.dumps(tree))


def load_state(folder: Path) -> dict:
    """The trainer state of a checkpoint folder; any damage is one CheckpointError line."""
    from kaoffline.data.validate import read_json, read_safetensors

    where = folder / STATE_TREE
    hint = "start the run again in another --out"
    try:
        tree = read_json(where, dict)
        arrays = read_safetensors(folder / STATE_ARRAYS)
    except DataError as e:
        raise CheckpointError(f"{e}; the checkpoint cannot be read: {hint}") from None
    try:
        state = decode_tree(tree, arrays, str(where))
    except (TypeError, ValueError, AttributeError) as e:  # a well-formed JSON of another shape
        raise CheckpointError(
            f"{where}: not a trainer state tree ({type(e).__name__}: {str(e)[:100]}); {hint}"
        ) from None
    if not isinstance(state, dict):
        raise CheckpointError(f"{where}: expected a trainer state (a JSON object)")
    return state


# -- the replay buffer in append-only chunks ------------------------------------------------------
def _chunks(folder: Path) -> list[tuple[int, int, Path]]:
    out = []
    for p in folder.glob("*.npz") if folder.is_dir() else ():
        first, _, stop = p.stem.partition("-")
        if first.isdigit() and stop.isdigit():
            out.append((int(first), int(stop), p))
    return sorted(out)


def save_replay_chunk(folder: Path, replay: EpisodeBuffer, saved: int, committed: list[list[int]]) -> list[list[int]]:
    """Write the episodes stored since serial `saved` as one chunk (atomic: written beside,
    renamed); return the (first, stop) of the chunks the next checkpoint commits: those of
    `committed` still holding a held episode, and the new one."""
    folder.mkdir(parents=True, exist_ok=True)
    oldest = replay.stored - replay.size
    keep = [[a, b] for a, b in committed if b > oldest]
    first = max(saved, replay.stored - replay.max_episodes)
    if first >= replay.stored:
        return keep
    rows = replay.rows(first, replay.stored)
    tmp = folder / f".{first:010d}-{replay.stored:010d}.tmp.npz"
    np.savez(tmp, **{k: replay.data[k][rows] for k in CHUNK_FIELDS})
    os.replace(tmp, folder / f"{first:010d}-{replay.stored:010d}.npz")
    return keep + [[first, replay.stored]]


def prune_replay_chunks(folder: Path, committed: list[list[int]]) -> None:
    """Drop every chunk the checkpoint does not commit: overwritten ones, and any an interrupted
    epoch left."""
    keep = {(a, b) for a, b in committed}
    for first, stop, p in _chunks(folder):
        if (first, stop) not in keep:
            p.unlink()
    for p in folder.glob(".*.tmp.npz"):
        p.unlink()


def load_buffer_chunks(folder: Path, replay: EpisodeBuffer, counters: dict, future_keys: np.ndarray | None) -> None:
    """Fill `replay` with the committed episodes (the chunks `counters["chunks"]` names):
    serial s lives in row s % max_episodes."""
    size, stored = int(counters["size"]), int(counters["stored"])
    chunks = counters["chunks"]
    if not isinstance(chunks, list) or not all(
        isinstance(c, list) and len(c) == 2 and all(isinstance(x, int) for x in c) for c in chunks
    ):
        raise CheckpointError(
            f"{folder}: the checkpoint's replay chunks are {str(chunks)[:80]}, expected [first, stop] pairs"
        )
    if size != min(stored, replay.max_episodes):
        raise CheckpointError(
            f"{folder}: the checkpoint holds {size} of {stored} episodes, a buffer of "
            f"{replay.max_episodes} would hold {min(stored, replay.max_episodes)}"
        )
    oldest = stored - size
    covered = np.zeros(size, bool)
    for first, stop in counters["chunks"]:
        p = folder / f"{int(first):010d}-{int(stop):010d}.npz"
        lo, hi = max(first, oldest), min(stop, stored)
        if lo >= hi:
            continue
        if covered[lo - oldest : hi - oldest].any():
            raise CheckpointError(f"{p}: overlaps another committed replay chunk")
        part = _read_chunk(p, replay, stop - first)
        rows = replay.rows(lo, hi)
        for k, v in part.items():
            replay.data[k][rows] = v[lo - first : hi - first]
        covered[lo - oldest : hi - oldest] = True
    if not covered.all():
        missing = oldest + int(np.flatnonzero(~covered)[0])
        raise CheckpointError(
            f"{folder}: no replay chunk holds episode {missing} (the checkpoint holds {oldest}..{stored - 1})"
        )
    replay.stored = stored
    replay.data["future_keys"][replay.rows(oldest, stored)] = future_keys if future_keys is not None else UNKNOWN_KEY


def _read_chunk(p: Path, replay: EpisodeBuffer, n: int) -> dict[str, np.ndarray]:
    """One replay chunk: `n` episodes of every CHUNK_FIELDS array, each of the buffer's episode
    shape and dtype, finite."""
    part = read_plain_npz(p, CHUNK_FIELDS, lambda k: str(replay.data[k].dtype), CheckpointError, "replay array")
    missing = [k for k in CHUNK_FIELDS if k not in part]
    if missing:
        raise CheckpointError(f"{p}: replay chunk has no array {missing[0]!r} (expected {', '.join(CHUNK_FIELDS)})")
    for k, v in part.items():
        want = (n, *replay.data[k].shape[1:])
        if v.shape != want or v.dtype != replay.data[k].dtype:
            raise CheckpointError(
                f"{p}: replay array {k!r} is {v.dtype}{v.shape}, expected {replay.data[k].dtype}{want} "
                f"({n} episodes, as the chunk's name says)"
            )
        # r_orig / r_final are uninitialised in a run without credit assignment: only the transitions are checked
        if k in ("o", "ag", "g", "u") and not np.isfinite(v.sum(dtype=np.float64)) and not np.isfinite(v).all():
            raise CheckpointError(f"{p}: replay array {k!r} holds NaN or inf values, expected finite values")
    return part
