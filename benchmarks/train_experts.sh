#!/usr/bin/env bash
# Train (or resume) the expert bank, one task after another, each into benchmarks/experts/<task>/.
# Re-running it skips shipped experts and resumes interrupted ones from benchmarks/experts/.snapshots/.
# Usage: benchmarks/train_experts.sh TASK [TASK ...]   (logs: benchmarks/experts/logs/<task>.log)
set -uo pipefail
cd "$(dirname "$0")/.."
mkdir -p benchmarks/experts/logs
for task in "$@"; do
  echo "$(date -u +%FT%TZ) start $task" >> benchmarks/experts/logs/queue.log
  .venv/bin/acpstudy experts train --task "$task" >> "benchmarks/experts/logs/$task.log" 2>&1
  rc=$?  # before $(date) below resets it
  echo "$(date -u +%FT%TZ) end $task (exit $rc)" >> benchmarks/experts/logs/queue.log
done
