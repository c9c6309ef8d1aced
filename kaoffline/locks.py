"""Writer locks: one process at a time writes a dataset, a run directory or an eval folder.

    with writer_lock("datasets/push", flag="--out"):
        ...   # collect into datasets/push

The lock is an exclusive `fcntl.flock` on `.<name>.lock` beside the target (`datasets/.push.lock`):
beside, not inside, because annotate, convert and the atomic folders build the target elsewhere
and rename it into place, and `ka train policy` refuses a new run directory that holds other files.
The kernel drops a flock when its process dies, kill -9 included, so a lock is never stale. A
second writer is refused at once (`WriterBusy`), naming the holder from what the holder wrote into
the file: pid, command line, start time, host. Readers never take it: writers commit by atomic
renames, so a reader sees a whole state without it.

The file is removed when the lock is released (while still held, so a waiter re-checks that it
locked the file at the path, not a removed one): a finished or refused writer leaves nothing
behind; a killed one leaves a file that nothing holds, which the next writer takes over.

A lock is re-entrant in the thread that holds it (the reproduce trial holds its run's lock around
train_policy, which takes it again); another thread or process is refused.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import shlex
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

_COMMAND: str | None = None  # the command line the lock file records (set by the `ka` CLI)
_HELD: dict[str, list] = {}  # lock file -> [fd, depth, thread id] of the locks this process holds
_GUARD = threading.Lock()
READ_TRIES = 20  # a holder writes its record just after its flock: a refused writer re-reads a moment for it
MAX_COMMAND = 500  # characters of the holder's command line kept in the refusal


class WriterBusy(OSError):
    """Another process (or thread) is writing this target: an OSError, as the flock's own refusal
    is (and one of kaoffline.errors.KaError). Not a DataError: kaoffline.data's writers import this
    module, so it imports nothing of kaoffline at its top."""


def set_command(argv: list[str]) -> None:
    """The command line to record in the locks this process takes (`ka` sets `ka collect ...`)."""
    global _COMMAND
    _COMMAND = shlex.join(argv)


def command_line() -> str:
    return _COMMAND or shlex.join([Path(sys.executable).name, *sys.argv])


def lock_path(target: str | Path) -> Path:
    """`.<name>.lock` beside the target, symlinks resolved: two spellings of one folder share a lock."""
    p = Path(target).resolve()
    return p.with_name(f".{p.name or 'root'}.lock")


def read_holder(path: str | Path) -> dict | None:
    """What the holder (or the last holder, if it was killed) wrote into the lock file."""
    try:
        return _parse(Path(path).read_bytes())
    except FileNotFoundError:
        return None


def describe(holder: dict | None) -> str:
    """`pid N (COMMAND started at TIME)`, with ` on HOST` when it is another machine's."""
    if not holder:
        return "another process (starting up)"
    where = "" if holder.get("host") in (None, socket.gethostname()) else f" on {holder['host']}"
    cmd = holder.get("command") or "?"
    cmd = cmd if len(cmd) <= MAX_COMMAND else cmd[:MAX_COMMAND] + "..."
    return f"pid {holder.get('pid', '?')}{where} ({cmd} started at {holder.get('started', '?')})"


@contextlib.contextmanager
def writer_lock(target: str | Path, flag: str = "--out", wait_s: float = 0.0) -> Iterator[Path]:
    """Hold the writer lock of `target` for the block; refused with one line naming the holder
    (`WriterBusy`) if another writer has it (after waiting up to `wait_s`). Take it after the
    inputs are checked and before the target is read for continuing or checked for existing: a
    check made before the lock may be stale once it is held. Creates the missing parent folders."""
    path = lock_path(target)
    _check_creatable(Path(target), path.parent)
    path.parent.mkdir(parents=True, exist_ok=True)

    def refused(holder: dict | None) -> Exception:
        return WriterBusy(f"{target} is being written by {describe(holder)}; wait for it or choose another {flag}")

    with held(path, wait_s, refused):
        yield path


@contextlib.contextmanager
def held(
    path: str | Path, wait_s: float = 0.0, refused: Callable[[dict | None], Exception] | None = None
) -> Iterator[None]:
    """An exclusive flock on the file `path` for the block (the primitive under `writer_lock`);
    `refused(holder)` is the error raised when another holder keeps it past `wait_s`."""
    path = Path(path)
    key, me = os.path.abspath(path), threading.get_ident()
    with _GUARD:
        mine = _HELD.get(key)
        if mine is not None and mine[2] == me:
            mine[1] += 1
    if mine is not None and mine[2] == me:
        try:
            yield
        finally:
            with _GUARD:
                mine[1] -= 1
        return
    fd = _acquire(path, wait_s, refused or (lambda h: WriterBusy(f"{path}: held by {describe(h)}")))
    with _GUARD:
        _HELD[key] = [fd, 1, me]
    try:
        yield
    finally:
        with _GUARD:
            del _HELD[key]
        _release(path, fd)


def _acquire(path: Path, wait_s: float, refused) -> int:
    deadline = time.monotonic() + wait_s
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            if e.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                os.close(fd)
                raise
            holder = _holder_of(fd)
            os.close(fd)
            left = deadline - time.monotonic()
            if left <= 0:
                raise refused(holder) from None
            time.sleep(min(0.5, left))
            continue
        except BaseException:
            os.close(fd)
            raise
        if _is_at(fd, path):
            break
        os.close(fd)  # the holder before us removed this file as we opened it: lock the one at the path
    record = {
        "pid": os.getpid(),
        "command": command_line(),
        "started": time.strftime("%Y-%m-%d %H:%M:%S"),
        "host": socket.gethostname(),
    }
    os.ftruncate(fd, 0)
    os.pwrite(fd, (json.dumps(record) + "\n").encode(), 0)
    return fd


def _release(path: Path, fd: int) -> None:
    try:
        if _is_at(fd, path):
            os.unlink(path)  # while held: a waiter that opened it finds it gone and opens the path again
    finally:
        os.close(fd)  # closing the descriptor drops the lock


def _is_at(fd: int, path: Path) -> bool:
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return False
    mine = os.fstat(fd)
    return (st.st_dev, st.st_ino) == (mine.st_dev, mine.st_ino)


def _holder_of(fd: int) -> dict | None:
    for _ in range(READ_TRIES):
        holder = _parse(os.pread(fd, 4096, 0))
        if holder is not None:
            return holder
        time.sleep(0.05)
    return None


def _parse(data: bytes) -> dict | None:
    try:
        holder = json.loads(data.decode(errors="replace"))
    except ValueError:
        return None
    return holder if isinstance(holder, dict) else None


def _check_creatable(target: Path, folder: Path) -> None:
    """The lock's folder can be made here: one line, as the writers' own checks say it."""
    from kaoffline.data.schema import DataError  # here, not above: kaoffline.data imports this module

    probe = folder
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise DataError(f"{target}: cannot create a folder here ({probe} is a file)")
    if not os.access(probe, os.W_OK):
        raise DataError(f"{target}: cannot write here ({probe} is not writable)")
