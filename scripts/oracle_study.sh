#!/usr/bin/env bash
# The oracle strategies' upper bound, offline (docs/decisive.md): one FetchSlide dataset, annotated
# three ways, trained on three times, each best policy scored on the same deterministic episodes.
#
#   PRED=../grid/paper/predictors/<hash>/predictor bash scripts/oracle_study.sh
#
# - data: `ka collect` of EPISODES episodes of BEHAVIOUR (default: random strikes, what the grid's
#   Slide predictor was trained on, other seeds; or a policy checkpoint) with NOISE / RANDOM_EPS,
#   with the simulator state that `--decisive` replays from;
# - none: the dataset as collected; ca1: `ka annotate --strategy ca1` with the predictor PRED;
#   oracle-ca1: `ka annotate --strategy oracle-ca1` (the decisive step found by exact replay);
# - each: `ka train policy --mode offline --her final --ca <method>`, WORKERS workers, EPOCHS epochs,
#   seed SEED; then `ka eval` of its best policy on EVAL episodes, and `ka report` of the three.
#
# Every step is skipped when its output exists, and training resumes: rerun the same command to
# continue. Datasets and runs go to WORK (outside the checkout); the report to OUT.
set -euo pipefail
cd "$(dirname "$0")/.."
PRED=${PRED:?set PRED to a FetchSlide predictor folder from ka train predictor}
WORK=$(realpath -m "${WORK:-../oracle}")
OUT=${OUT:-results/oracle}
EPISODES=${EPISODES:-2000}
BEHAVIOUR=${BEHAVIOUR:-scripted-random-strike}
NOISE=${NOISE:-0.1}
RANDOM_EPS=${RANDOM_EPS:-0.0}
EPOCHS=${EPOCHS:-30}
WORKERS=${WORKERS:-1}
SEED=${SEED:-0}
EVAL=${EVAL:-1000}
PROCS=${PROCS:-2}   # processes for collection and the replays
export HF_HUB_OFFLINE=1 MUJOCO_GL=egl
KA=.venv/bin/ka
mkdir -p "$WORK"

$KA collect --env FetchSlide-v4 --policy "$BEHAVIOUR" --noise-std "$NOISE" --random-eps "$RANDOM_EPS" --episodes "$EPISODES" \
  --seed 100 --workers "$PROCS" --out "$WORK/data" --no-progress
for s in ca1 oracle-ca1; do
  [ -d "$WORK/data-$s" ] || $KA annotate --dataset "$WORK/data" --predictor "$PRED" --strategy "$s" --workers "$PROCS" \
    --no-progress --out "$WORK/data-$s"
done

runs=() evals=()
for m in none ca1 oracle-ca1; do
  data="$WORK/data"; [ "$m" = none ] || data="$WORK/data-$m"
  run="$WORK/runs/$m-s$SEED"
  $KA train policy --env FetchSlide-v4 --mode offline --her final --ca "$m" --dataset "$data" --workers "$WORKERS" \
    --epochs "$EPOCHS" --seed "$SEED" --no-progress --out "$run" | tail -n 3
  [ -f "$run/eval-best/eval.json" ] || $KA eval --policy "$run" --env FetchSlide-v4 --episodes "$EVAL" --no-progress \
    --out "$run/eval-best"
  runs+=(--run "$m=$run") evals+=(--eval "$m=$run/eval-best")
done
$KA report "${runs[@]}" "${evals[@]}" --dataset "$WORK/data-oracle-ca1" --out "$OUT" \
  --budget "FetchSlide-v4 offline, HER final: $EPISODES episodes of $BEHAVIOUR (seed 100, noise $NOISE, random actions $RANDOM_EPS), $WORKERS worker(s), $EPOCHS epochs, seed $SEED; best policy on $EVAL episodes"
