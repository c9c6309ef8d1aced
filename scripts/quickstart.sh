#!/usr/bin/env bash
# The README's first command: install, then run the pipeline end to end on a small budget.
# Today the pipeline is collection: 50 scripted + 50 random FetchPush-v4 episodes, LeRobot + MCAP.
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m pip install -q uv
python3 -m uv sync --frozen
export HF_HUB_OFFLINE=1 MUJOCO_GL=egl
OUT=${OUT:-out/quickstart}
.venv/bin/ka collect --env FetchPush-v4 --policy scripted --noise-std 0.1 --episodes 50 --seed 0 --workers 2 --format both --out "$OUT/push-scripted"
.venv/bin/ka collect --env FetchPush-v4 --policy random --episodes 50 --seed 1 --workers 2 --out "$OUT/push-random"
