#!/usr/bin/env bash
# One queue of Table I entries on one core: benchmarks/table1.sh once per entry, in order, each
# entry's settings exported for its run only.
#
#   benchmarks/queue.sh CORE COMMITTED ENTRY...        ENTRY = TASK:METHODS[:NAME=VALUE,NAME=VALUE...]
#
# CORE: taskset's CPU list (0, 1, 0-1). COMMITTED: this queue's copy of the storage, table1.sh's
# COMMITTED: the queues share one working storage, runs/table1.db, and each backs it up into a
# file of its own, so that two backups never write one file; the wrap-up backs runs/table1.db up
# into benchmarks/results/reproduction/studies.db (COMMANDS.md there). TREE: the worktree to run
# from (default: this checkout), so that the checkout can change while the queue runs; the venv,
# the working storage, the checkpoints and the expert bank are this checkout's. Run this
# checkout's copy of the script (its location names the checkout). EVAL_SCREEN: 5 unless set.
# The reproduction's queues, e.g. (COMMANDS.md):
#
#   git worktree add --detach /tmp/t3 HEAD
#   TREE=/tmp/t3 nohup benchmarks/queue.sh 0 runs/committed-c0.db \
#     "HumanoidStandup-v5:acp:SEARCH=1,SEARCH_SEEDS=1,EVAL_SCREEN_Z=3,SEARCH_EVAL_FAR=5" > runs/q0.log 2>&1 &
set -uo pipefail
if [ $# -lt 3 ]; then
  echo "usage: benchmarks/queue.sh CORE COMMITTED TASK:METHODS[:NAME=VALUE,...]..." >&2
  exit 2
fi
core=$1 committed=$2
shift 2
repo=$(cd "$(dirname "$0")/.." && pwd)
tree=$(cd "${TREE:-$repo}" && pwd)
mkdir -p "$(dirname "$committed")"  # table1.sh runs in the tree: the path is made absolute here
committed=$(cd "$(dirname "$committed")" && pwd)/$(basename "$committed")
export BIN=${BIN:-$repo/.venv/bin} PYTHONPATH=$tree ACPSTUDY_EXPERT_BANK=$repo/benchmarks/experts \
  WORK=${WORK:-$repo/runs/table1.db} COMMITTED=$committed \
  CHECKPOINTS=${CHECKPOINTS:-$repo/benchmarks/results/reproduction/checkpoints} \
  EVAL_SCREEN=${EVAL_SCREEN-5} OMP_NUM_THREADS=1
cd "$tree"
for entry in "$@"; do
  IFS=: read -r task methods extra <<<"$entry"
  echo "### start $entry $(date -u +%FT%TZ)"
  (
    IFS=, read -ra settings <<<"$extra"
    for kv in "${settings[@]}"; do export "$kv"; done
    TASKS=$task METHODS=$methods exec taskset -c "$core" benchmarks/table1.sh
  )
  echo "### done $entry rc=$? $(date -u +%FT%TZ)"
done
