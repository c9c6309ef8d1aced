#!/usr/bin/env bash
# The test command of the README: fast tests (slow ones: scripts/test.sh -m slow).
set -euo pipefail
cd "$(dirname "$0")/.."
export HF_HUB_OFFLINE=1 MUJOCO_GL=egl
exec .venv/bin/python -m pytest -q "$@"
