#!/usr/bin/env bash
# The paper grid on this machine, in the background, beside other work:
#
#   bash scripts/grid.sh start    # start it, or continue it where it stopped (the same `ka reproduce`)
#   bash scripts/grid.sh start --only push   # extra arguments go to `ka reproduce` (here: only FetchPush)
#   bash scripts/grid.sh status   # is it running; the last lines of its log
#   bash scripts/grid.sh stop     # kill -9 (what kill -9 loses: the epoch in flight of each run)
#   bash scripts/grid.sh export   # the report, the runs' records and new policies into results/paper and policies/
#
# GRID (default $KAOFFLINE_GRID, else ../grid/paper beside the checkout) lives outside the checkout: a new checkout of the repo drops
# ignored folders like runs/, and the grid's checkpoints are far too large to commit. What the
# export commits is enough to go on elsewhere: experiments/paper.toml names results/paper as its
# records, so on a new machine `start` trains only what no record finished (docs/reproduce.md).
#
# The grid runs from a frozen copy of the code, a git worktree of the commit it was first started
# at (recorded in $GRID/code.commit), with its own venv: edits to this checkout never reach a
# trial that starts or resumes later, so every run of the grid is made by one version of the
# trainer. To move the grid to newer code on purpose, edit code.commit (resume keys still apply).
set -euo pipefail
cd "$(dirname "$0")/.."
REPO=$PWD
GRID=$(realpath -m "${GRID:-${KAOFFLINE_GRID:-$REPO/../grid/paper}}")   # default: beside the checkout
LOG="$(dirname "$GRID")/$(basename "$GRID").log"
# the checkout's spec, by absolute path: its `records` (relative to the spec file) are then this
# checkout's results/paper, every run committed so far; the frozen worktree's own copy holds only
# the records of the commit it was frozen at, so a new machine would train finished runs again
SPEC=$REPO/experiments/paper.toml

frozen_code() {  # prints the frozen worktree's path, creating it (and its venv) when missing
  mkdir -p "$GRID"
  local code; code="$(dirname "$GRID")/code"
  # a new grid folder takes the commit of the frozen worktree already beside it (a grid folder lost
  # while its code survived), else this checkout's HEAD
  if [ ! -f "$GRID/code.commit" ]; then
    local from=$REPO; [ -d "$code" ] && from=$code
    local found; found=$(git -C "$from" rev-parse HEAD 2>/dev/null || true)
    if ! [[ $found =~ ^[0-9a-f]{40}$ ]]; then
      echo "grid: $code is not a git worktree (no commit to freeze): remove it and start again" >&2; exit 2
    fi
    echo "$found" >"$GRID/code.commit"
  fi
  local commit; commit=$(cat "$GRID/code.commit")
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
    shift
    if [ -n "$(driver_pids)" ]; then echo "grid: already running (pid $(driver_pids | tr '\n' ' '))"; exit 0; fi
    code=$(frozen_code)
    # setsid + nohup: the grid outlives this shell; stdin from /dev/null so nothing waits on a terminal
    (cd "$code" && setsid nohup .venv/bin/ka reproduce "$SPEC" --out "$GRID" --no-progress "$@" >>"$LOG" 2>&1 </dev/null &)
    echo "grid: started from $code at $(cut -c1-12 "$GRID/code.commit") (log $LOG)"
    ;;
  stop)
    pids=$(driver_pids)
    if [ -z "$pids" ]; then echo "grid: not running"; exit 0; fi
    # `start` makes the driver a session leader (setsid): its Ray (GCS, raylet, trials) lives in that
    # session, so killing the session stops this grid and no other Ray on the machine
    for pid in $pids; do pkill -9 -s "$pid" || true; done
    echo "grid: stopped (run the start command to continue)"
    ;;
  status)
    if [ -n "$(driver_pids)" ]; then echo "grid: running (pid $(driver_pids | tr '\n' ' '))"; else echo "grid: not running"; fi
    [ -f "$LOG" ] && tail -n 5 "$LOG"
    ;;
  export)
    # the report only reads the run directories (and the records): this checkout's code draws it,
    # so a new table in the report reaches runs the frozen code trained
    frozen_code >/dev/null
    .venv/bin/ka reproduce "$SPEC" --out "$GRID" --report-only >/dev/null
    # report, runs (config, progress, evaluations with their episodes), predictors; records of runs
    # this grid does not hold (finished on an earlier machine) are kept
    .venv/bin/python -m kaoffline.reproduce.export --out "$GRID" --to results/paper
    # each finished run's best policy into the zoo, once: a change of machine loses no trained policy
    .venv/bin/python -m kaoffline.reproduce.export --out "$GRID" --policies | while read -r run name; do
      [ -e "policies/$name" ] || .venv/bin/python scripts/export_policy.py --run "$run" --out "policies/$name"
    done
    .venv/bin/python scripts/zoo_table.py   # policies/README.md, from every policy's provenance
    echo "grid: exported to results/paper and policies/"
    ;;
  *)
    echo "usage: bash scripts/grid.sh start|status|stop|export" >&2; exit 2 ;;
esac
