#!/usr/bin/env bash
# The README's first command: install, then run the pipeline end to end on a small budget.
# Today: collect 50 scripted + 50 random FetchPush-v4 episodes (LeRobot + MCAP), train the
# rewards predictor (5 epochs), annotate the scripted episodes with CA_1. Re-running starts from
# scratch (the folder is removed first).
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m pip install -q uv
python3 -m uv sync --frozen
export HF_HUB_OFFLINE=1 MUJOCO_GL=egl
OUT=${OUT:-out/quickstart}
rm -rf "$OUT"
.venv/bin/ka collect --env FetchPush-v4 --policy scripted --noise-std 0.1 --episodes 50 --seed 0 --workers 2 --format both --out "$OUT/push-scripted"
.venv/bin/ka collect --env FetchPush-v4 --policy random --episodes 50 --seed 1 --workers 2 --out "$OUT/push-random"
.venv/bin/ka train predictor --dataset "$OUT/push-scripted" --dataset "$OUT/push-random" --out "$OUT/predictor" \
    --epochs 5 --lr 1e-3 --seed 0
.venv/bin/ka annotate --dataset "$OUT/push-scripted" --predictor "$OUT/predictor" --strategy ca1 \
    --distribution-length 5 --out "$OUT/push-scripted-ca1"
echo "quickstart artefacts under $OUT/: push-scripted (LeRobot + mcap/), push-random, predictor/ (loss.png, metrics.json), push-scripted-ca1"
