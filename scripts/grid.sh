#!/usr/bin/env bash
# The paper grid on this machine, in the background, beside other work:
#
#   bash scripts/grid.sh start    # start it, or continue it where it stopped (the same `ka reproduce`)
#   bash scripts/grid.sh status   # is it running; the last lines of its log
#   bash scripts/grid.sh stop     # kill -9 (what kill -9 loses: the epoch in flight of each run)
#   bash scripts/grid.sh export   # the report of what has finished, and the runs' progress, into results/paper
#
# GRID (default /work/grid/paper) lives outside the checkout: a new checkout of the repo drops
# ignored folders like runs/, and the grid's checkpoints are far too large to commit.
#
# The grid runs from a frozen copy of the code, a git worktree of the commit it was first started
# at (recorded in $GRID/code.commit), with its own venv: edits to this checkout never reach a
# trial that starts or resumes later, so every run of the grid is made by one version of the
# trainer. To move the grid to newer code on purpose, edit code.commit (resume keys still apply).
set -euo pipefail
cd "$(dirname "$0")/.."
REPO=$PWD
GRID=${GRID:-/work/grid/paper}
LOG="$(dirname "$GRID")/$(basename "$GRID").log"
SPEC=experiments/paper.toml

frozen_code() {  # prints the frozen worktree's path, creating it (and its venv) when missing
  mkdir -p "$GRID"
  [ -f "$GRID/code.commit" ] || git -C "$REPO" rev-parse HEAD >"$GRID/code.commit"
  local commit; commit=$(cat "$GRID/code.commit")
  local code; code="$(dirname "$GRID")/code"
  if [ -d "$code" ] && [ "$(git -C "$code" rev-parse HEAD)" != "$commit" ]; then
    echo "grid: $code is at $(git -C "$code" rev-parse --short HEAD), $GRID/code.commit says ${commit:0:12}: remove one of them" >&2; exit 2
  fi
  if [ ! -x "$code/.venv/bin/ka" ]; then
    git -C "$REPO" worktree prune
    [ -d "$code" ] || git -C "$REPO" worktree add --detach "$code" "$commit" >&2
    (cd "$code" && (python3 -m uv --version >/dev/null 2>&1 || python3 -m pip install -q uv) \
      && python3 -m uv sync --frozen --inexact --compile-bytecode -q) >&2
  fi
  echo "$code"
}
export HF_HUB_OFFLINE=1 MUJOCO_GL=egl

driver_pids() { pgrep -f "ka reproduce $SPEC --out $GRID( |$)" || true; }

case "${1:-status}" in
  start)
    if [ -n "$(driver_pids)" ]; then echo "grid: already running (pid $(driver_pids | tr '\n' ' '))"; exit 0; fi
    code=$(frozen_code)
    # setsid + nohup: the grid outlives this shell; stdin from /dev/null so nothing waits on a terminal
    (cd "$code" && setsid nohup .venv/bin/ka reproduce "$SPEC" --out "$GRID" --no-progress >>"$LOG" 2>&1 </dev/null &)
    echo "grid: started from $code at $(cut -c1-12 "$GRID/code.commit") (log $LOG)"
    ;;
  stop)
    pids=$(driver_pids)
    if [ -z "$pids" ]; then echo "grid: not running"; exit 0; fi
    kill -9 $pids
    # the trial processes die with the driver within seconds; Ray's helper processes of that session too
    sleep 5
    pkill -9 -f "ray::" || true
    echo "grid: stopped (run the start command to continue)"
    ;;
  status)
    if [ -n "$(driver_pids)" ]; then echo "grid: running (pid $(driver_pids | tr '\n' ' '))"; else echo "grid: not running"; fi
    [ -f "$LOG" ] && tail -n 5 "$LOG"
    ;;
  export)
    # the report only reads the run directories: this checkout's code draws it, so a new table in
    # the report reaches runs the frozen code trained
    frozen_code >/dev/null
    .venv/bin/ka reproduce "$SPEC" --out "$GRID" --report-only >/dev/null
    dest=results/paper
    rm -rf "$dest.tmp" && mkdir -p "$dest.tmp/runs"
    cp -r "$GRID/report/." "$dest.tmp/report"
    # the predictors are small and safe to load (safetensors): kept so a lost machine need not rebuild them
    for p in "$GRID"/predictors/*/; do
      mkdir -p "$dest.tmp/predictors/$(basename "$p")"
      cp "$p/recipe.json" "$dest.tmp/predictors/$(basename "$p")/" 2>/dev/null || true
      [ -d "$p/predictor" ] && cp -r "$p/predictor" "$dest.tmp/predictors/$(basename "$p")/"
    done
    for run in "$GRID"/*/*/; do
      [ -f "$run/progress.csv" ] || continue
      name="$(basename "$(dirname "$run")")/$(basename "$run")"
      mkdir -p "$dest.tmp/runs/$name"
      cp "$run/config.json" "$run/progress.csv" "$dest.tmp/runs/$name/"
      for ev in eval-best eval-last; do
        [ -f "$run/$ev/eval.json" ] && mkdir -p "$dest.tmp/runs/$name/$ev" && cp "$run/$ev/eval.json" "$dest.tmp/runs/$name/$ev/"
      done
    done
    # only what the export makes is replaced: other results kept under $dest (key actions, ...) stay
    mkdir -p "$dest"
    for part in report runs predictors; do
      rm -rf "$dest/$part.old"; [ -e "$dest/$part" ] && mv "$dest/$part" "$dest/$part.old"
      if [ -e "$dest.tmp/$part" ]; then mv "$dest.tmp/$part" "$dest/$part"; fi
      rm -rf "$dest/$part.old"
    done
    rm -rf "$dest.tmp"
    echo "grid: exported to $dest"
    ;;
  *)
    echo "usage: bash scripts/grid.sh start|status|stop|export" >&2; exit 2 ;;
esac
