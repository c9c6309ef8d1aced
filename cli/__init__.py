"""The `ka` command line: thin commands over the library.

This folder installs as the package `kaoffline.cli` (pyproject's `package-dir` maps
`kaoffline.cli` to `cli/`), so `from kaoffline.cli.main import main` names this folder's main.py;
`tests/test_packaging.py` checks the mapping.
"""
