"""No tracked file names a folder of the machine it was made on: defaults are relative to the
checkout or an environment variable, and records name paths relative to the repo (a user's
checkout has none of those folders). uv.lock is exempt (its registry URLs are not paths)."""

import re
import subprocess
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# this machine's own folders: the one the checkout sits in, the temp folder and the home folder
MACHINE = sorted({f"{p}/" for p in (ROOT.parent, Path(tempfile.gettempdir()), Path.home()) if p != Path("/")})
PATH = re.compile("|".join(rf"(?<![\w.~$/-]){re.escape(m)}" for m in MACHINE))
SKIP = (".png", ".gif", ".mp4", ".npz", ".safetensors", ".parquet", ".mcap")


def test_no_tracked_file_names_an_absolute_machine_path():
    listed = subprocess.run(["git", "-C", str(ROOT), "ls-files"], capture_output=True, text=True, check=True)
    hits = []
    for name in listed.stdout.split():
        if name == "uv.lock" or name.endswith(SKIP):
            continue
        try:
            text = (ROOT / name).read_text()
        except (UnicodeDecodeError, FileNotFoundError):
            continue
        hits += [
            f"{name}:{i}: {line.strip()[:120]}" for i, line in enumerate(text.splitlines(), 1) if PATH.search(line)
        ]
    assert not hits, "\n".join(hits[:20])


def test_the_pattern_finds_a_machine_path():
    beside = MACHINE[0] if MACHINE else "/"
    assert not MACHINE or PATH.search(f'"out": "{beside}grid/paper/push/ca1-s0"')
    assert not PATH.search('"out": "../grid/paper/push/ca1-s0"') and not PATH.search("/proc/cpuinfo")
    assert not PATH.search(f"$OUT{beside}x")
