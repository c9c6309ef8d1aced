#!/usr/bin/env bash
# CA_2 with a short offset on FetchPush: the grid's push/ca2-s1 run again with `--offset-length O`
# (default 5) instead of the paper's "up to the first success", everything else the same (the
# grid's predictor, seed, 200 epochs, 1 worker), then both beside the grid's none and CA_1 runs of
# that seed, evaluated on the same 1000 goals (`ka eval --seed 0`, as the grid) and paired by goal.
#
#   bash scripts/push_ca2_offset.sh            # GRID=../grid/paper WORK=../ablation SEED=1 O=5 OUT=results/ablation/push-ca2-offset-s$SEED
#
# A diagnosis, not a setting of the grid: `results/paper/ca2_spans.md` found that on FetchPush the
# actions CA_2 credits come while the arm is still pushing. Training resumes and an evaluation
# that exists is kept: rerun the same command to continue.
set -euo pipefail
cd "$(dirname "$0")/.."
GRID=$(realpath -m "${GRID:-${KAOFFLINE_GRID:-../grid/paper}}")
WORK=$(realpath -m "${WORK:-../ablation}")
O=${O:-5}
SEED=${SEED:-1}
OUT=${OUT:-results/ablation/push-ca2-offset-s$SEED}
KA=.venv/bin/ka
export HF_HUB_OFFLINE=1
RUN="$WORK/push-ca2-O$O-s$SEED"
PRED=$(python3 -c "import json, sys; print(json.load(open(sys.argv[1]))['predictor'])" "$GRID/push/ca2-s$SEED/config.json")
$KA train policy --env FetchPush-v4 --out "$RUN" --predictor "$PRED" --ca ca2 --her final --epochs 200 --workers 1 \
    --seed "$SEED" --test-episodes 20 --precision bf16 --rollout-procs 1 --learner-threads 1 --offset-length "$O" --no-progress
EVAL="$WORK/eval-O$O-s$SEED"
for which in best last; do
    [ -f "$EVAL-$which/eval.json" ] || $KA eval --policy "$RUN/checkpoints/$which" --env FetchPush-v4 \
        --episodes 1000 --seed 0 --out "$EVAL-$which" --no-progress
done
$KA report --run "ca2-O$O=$RUN" --run ca2="$GRID/push/ca2-s$SEED" --run none="$GRID/push/none-s$SEED" --run ca1="$GRID/push/ca1-s$SEED" \
    --eval "ca2-O$O=$EVAL-best" --eval ca2="$GRID/push/ca2-s$SEED/eval-best" \
    --eval none="$GRID/push/none-s$SEED/eval-best" --eval ca1="$GRID/push/ca1-s$SEED/eval-best" \
    --budget "FetchPush-v4, seed $SEED, 200 epochs, 1 worker, HER final, D = 5, the grid's predictor; best policies on 1000 evaluation episodes (seed 0); ca2-O$O differs from the grid's ca2 run only in --offset-length $O" \
    --out "$OUT"
# the run's settings, curve and evaluations beside the report
KEEP="$OUT/ca2-O$O-s$SEED"
mkdir -p "$KEEP/eval-best" "$KEEP/eval-last"
cp "$RUN/config.json" "$RUN/progress.csv" "$KEEP/"
for which in best last; do cp "$EVAL-$which/eval.json" "$EVAL-$which/episodes.npz" "$KEEP/eval-$which/"; done
