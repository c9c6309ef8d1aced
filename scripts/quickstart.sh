#!/usr/bin/env bash
# The README's first command: install, then run the whole pipeline on a small budget and write a
# report. Budget (defaults): 50 scripted (noisy) + 50 random FetchPush-v4 episodes; predictor 5
# epochs; CA_1 annotation; DDPG+HER 3 epochs with and without CA_1 (HER final, seed 0, 1 worker,
# 50 cycles each); 200 evaluation episodes per policy; beside them, the same evaluation of the committed
# full-budget policy (policies/fetchpush-ca1-200ep: 200 epochs of the paper grid). About 5 minutes
# on 2 cores after install.
# Smaller budgets for tests: EPISODES, PRED_EPOCHS, RL_EPOCHS, CYCLES, EVAL_EPISODES.
# Re-running starts from scratch (the folder is removed first).
set -euo pipefail
cd "$(dirname "$0")/.."
if [ -z "${KA_SKIP_INSTALL:-}" ]; then
    python3 -m pip install -q uv
    python3 -m uv sync --frozen --compile-bytecode  # .pyc written once (PYTHONDONTWRITEBYTECODE is set here)
fi
export HF_HUB_OFFLINE=1 MUJOCO_GL=egl
OUT=${OUT:-out/quickstart}
EPISODES=${EPISODES:-50} PRED_EPOCHS=${PRED_EPOCHS:-5} RL_EPOCHS=${RL_EPOCHS:-3} CYCLES=${CYCLES:-50}
EVAL_EPISODES=${EVAL_EPISODES:-200}
FULL_POLICY=${FULL_POLICY:-policies/fetchpush-ca1-200ep}   # committed: what the pipeline gives at the paper's budget
KA=.venv/bin/ka
rm -rf "$OUT"
$KA collect --env FetchPush-v4 --policy scripted --noise-std 0.1 --episodes "$EPISODES" --seed 0 --workers 2 --format both --out "$OUT/push-scripted"
$KA collect --env FetchPush-v4 --policy random --episodes "$EPISODES" --seed 1 --workers 2 --out "$OUT/push-random"
$KA train predictor --dataset "$OUT/push-scripted" --dataset "$OUT/push-random" --out "$OUT/predictor" \
    --epochs "$PRED_EPOCHS" --lr 1e-3 --seed 0
$KA annotate --dataset "$OUT/push-scripted" --predictor "$OUT/predictor" --strategy ca1 \
    --distribution-length 5 --out "$OUT/push-scripted-ca1"
for CA in none ca1; do
    $KA train policy --env FetchPush-v4 --out "$OUT/runs/$CA" --dataset "$OUT/push-scripted-ca1" --predictor "$OUT/predictor" \
        --ca "$CA" --her final --epochs "$RL_EPOCHS" --cycles "$CYCLES" --seed 0 --no-progress
    $KA eval --policy "$OUT/runs/$CA" --env FetchPush-v4 --episodes "$EVAL_EPISODES" --out "$OUT/eval/$CA" --seed 0 --no-progress
done
$KA eval --policy "$FULL_POLICY" --env FetchPush-v4 --episodes "$EVAL_EPISODES" --out "$OUT/eval/ca1-200ep" --seed 0 --no-progress
BUDGET="collect ${EPISODES} scripted + ${EPISODES} random FetchPush-v4 episodes; predictor ${PRED_EPOCHS} epochs (lr 1e-3);"
BUDGET="$BUDGET DDPG+HER ${RL_EPOCHS} epochs x ${CYCLES} cycles (1 worker, HER final, seed 0, replay starts with the annotated scripted episodes);"
BUDGET="$BUDGET ${EVAL_EPISODES} evaluation episodes per policy;"
BUDGET="$BUDGET ca1-200ep: the committed policy $FULL_POLICY, trained at the paper's budget (200 epochs, see its README.md)"
$KA report --run none="$OUT/runs/none" --run ca1="$OUT/runs/ca1" --eval none="$OUT/eval/none" --eval ca1="$OUT/eval/ca1" \
    --eval ca1-200ep="$OUT/eval/ca1-200ep" --dataset "$OUT/push-scripted-ca1" --budget "$BUDGET" --out "$OUT/report"
cat <<DONE

quickstart artefacts under $OUT/:
  push-scripted/ (LeRobot + mcap/), push-random/      collected datasets (README.md = dataset card)
  predictor/ (loss.png, metrics.json)                  rewards predictor
  push-scripted-ca1/                                   annotated dataset (CA_1)
  runs/none, runs/ca1 (progress.csv, curves.png)       DDPG+HER without / with CA_1
  eval/none, eval/ca1 (eval.json, dot_maps.png)        evaluation of the best policies
  eval/ca1-200ep                                       the same for the committed 200-epoch CA_1 policy
  report/report.md                                     the report: numbers, curves, dot maps, a predicted-reward heatmap
DONE
