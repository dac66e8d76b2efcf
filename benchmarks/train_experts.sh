#!/usr/bin/env bash
# Train (or resume) the expert bank, one task after another, each into benchmarks/experts/<task>/.
# Re-running it skips shipped experts and resumes interrupted ones from benchmarks/experts/.snapshots/.
# Usage: benchmarks/train_experts.sh TASK [TASK ...]   (logs: <bank>/logs/<task>.log)
#
# To keep developing in the checkout while it runs (an expert's record names the git revision it
# was trained at, "-dirty" when the code was edited under it), run it from a worktree pinned at a
# commit, with the checkout's environment and bank:
#   git worktree add --detach /tmp/t1 HEAD && cd /tmp/t1 && BIN=/work/main/.venv/bin PYTHONPATH=/tmp/t1 \
#     ACPSTUDY_EXPERT_BANK=/work/main/benchmarks/experts taskset -c 1 benchmarks/train_experts.sh FetchSlide-v4
set -uo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-.venv/bin}
BANK=${ACPSTUDY_EXPERT_BANK:-benchmarks/experts}
mkdir -p "$BANK/logs"
for task in "$@"; do
  echo "$(date -u +%FT%TZ) start $task" >> "$BANK/logs/queue.log"
  "$BIN/acpstudy" experts train --task "$task" >> "$BANK/logs/$task.log" 2>&1
  rc=$?  # before $(date) below resets it
  echo "$(date -u +%FT%TZ) end $task (exit $rc)" >> "$BANK/logs/queue.log"
done
