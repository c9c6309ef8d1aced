"""No tracked file names a folder of the machine it was made on: defaults are relative to the
checkout or an environment variable, and records name paths relative to the repo (a user's
checkout has none of those folders). uv.lock is exempt (its registry URLs are not paths), and so
is this file (its examples are such paths)."""

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# the usual roots of a machine's own folders, and the folder this checkout sits in
MACHINE = ("/work/", "/tmp/", "/root/", "/home/") + ((f"{ROOT.parent}/",) if ROOT.parent != Path("/") else ())
PATH = re.compile("|".join(rf"(?<![\w.~$/-]){re.escape(m)}" for m in sorted(set(MACHINE))))


def test_no_tracked_file_names_an_absolute_machine_path():
    files = subprocess.run(
        ["git", "-C", str(ROOT), "ls-files"], capture_output=True, text=True, check=True
    ).stdout.split()
    hits = []
    for name in files:
        if name in ("uv.lock", "tests/test_no_machine_paths.py") or name.endswith(
            (".png", ".gif", ".mp4", ".npz", ".safetensors", ".parquet", ".mcap")
        ):
            continue
        try:
            text = (ROOT / name).read_text()
        except (UnicodeDecodeError, FileNotFoundError):
            continue
        for i, line in enumerate(text.splitlines(), 1):
            if PATH.search(line):
                hits.append(f"{name}:{i}: {line.strip()[:120]}")
    assert not hits, "\n".join(hits[:20])


def test_the_pattern_finds_a_machine_path():
    assert PATH.search('"out": "/work/grid/paper/push/ca1-s0"') and PATH.search("--out /tmp/x")
    assert (
        not PATH.search("--grid ../grid/paper") and not PATH.search("/proc/cpuinfo") and not PATH.search("$OUT/work/x")
    )
