#!/usr/bin/env bash
# The test command of the README: fast tests (slow ones: scripts/test.sh -m slow).
# Sets up the locked environment first when it is missing or stale (a no-op taking ~2 s otherwise).
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m uv --version >/dev/null 2>&1 || python3 -m pip install -q uv
python3 -m uv sync --frozen --inexact --compile-bytecode -q   # --inexact keeps the bench group; --compile-bytecode: PYTHONDONTWRITEBYTECODE is set on these machines
export HF_HUB_OFFLINE=1 MUJOCO_GL=egl
# the linter first (pyproject's [tool.ruff]): a style failure is a failure, and it takes a second
.venv/bin/ruff check --quiet . && .venv/bin/ruff format --check --quiet .
exec .venv/bin/python -m pytest -q "$@"
