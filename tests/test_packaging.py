"""pyproject.toml installs every subpackage: a wheel holds only the packages it lists (an editable
install finds the rest, so nothing else would notice)."""

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_every_subpackage_is_listed():
    tool = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    folders = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "kaoffline").rglob("__init__.py")}
    assert folders | {"kaoffline.cli"} == set(tool["packages"])
    assert tool["package-dir"]["kaoffline.cli"] == "cli"


def test_the_cli_folder_is_kaoffline_cli():
    import kaoffline.cli

    assert Path(kaoffline.cli.__file__).resolve().parent == ROOT / "cli"
