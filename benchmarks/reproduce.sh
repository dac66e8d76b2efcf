#!/usr/bin/env bash
# Table I of the paper reproduced with tuned studies (issue 6): for each task, an Optuna study of
# each method (NP, AP, PIRL, ACP and ACP's two ablations; 3 seeds per trial, budget 1e6, trial 0
# the default configuration), then `acpstudy export`, which re-runs each study's best trial on 3
# fresh seeds (1000-1002) and writes Table I, the ablations, the sweeps and the figures; and the
# rollout sweep (Fig. 3b) on the first task.
#
# Everything resumes: the studies live in $STORAGE, a study that already holds $TRIALS finished
# trials is left as it is, and stored re-evaluations are reused. Run it in the background:
#
#   nohup benchmarks/reproduce.sh > reproduce.log 2>&1 &
#   TASKS="InvertedPendulum-v5" TRIALS=12 benchmarks/reproduce.sh     # one task, fewer trials
#
# Settings (environment): TASKS, METHODS, TRIALS (finished trials per study, default 20),
# WORKERS (default 2), STORAGE (default sqlite:///runs/reproduction.db), OUT (default
# benchmarks/results/reproduction), SWEEP (1: run the n_rol sweep on the first task; default 1),
# BUDGET (fine-tuning steps per seed, default 1000000), PRUNER (default none; median cuts trials
# whose learning curve trails the others').
set -euo pipefail
cd "$(dirname "$0")/.."
TASKS=${TASKS:-"InvertedPendulum-v5 InvertedDoublePendulum-v5 Hopper-v5 Reacher-v5 FetchReach-v4"}
METHODS=${METHODS:-"np ap pirl acp acp-no-ext acp-no-res"}
TRIALS=${TRIALS:-20}
WORKERS=${WORKERS:-2}
STORAGE=${STORAGE:-sqlite:///runs/reproduction.db}
OUT=${OUT:-benchmarks/results/reproduction}
SWEEP=${SWEEP:-1}
BUDGET=${BUDGET:-1000000}
PRUNER=${PRUNER:-none}
BIN=${BIN:-.venv/bin}
mkdir -p runs "$OUT"

for task in $TASKS; do
  for method in $METHODS; do
    echo "== $task $method: $TRIALS trials, $WORKERS workers ($(date -u +%FT%TZ))"
    "$BIN/acpstudy" study run --task "$task" --method "$method" --storage "$STORAGE" \
      --workers "$WORKERS" --n-trials "$TRIALS" --budget "$BUDGET" --pruner "$PRUNER"
  done
done
if [ "$SWEEP" = 1 ]; then
  first=${TASKS%% *}
  echo "== $first: rollout sweep ($(date -u +%FT%TZ))"
  "$BIN/acpstudy" study sweep --task "$first" --over n_rol --storage "$STORAGE" --workers "$WORKERS"
fi
echo "== export ($(date -u +%FT%TZ))"
"$BIN/acpstudy" export --storage "$STORAGE" --out "$OUT" --workers "$WORKERS"
{
  echo "# How these results were made"
  echo
  echo "Command: \`TASKS=\"$TASKS\" METHODS=\"$METHODS\" TRIALS=$TRIALS WORKERS=$WORKERS BUDGET=$BUDGET PRUNER=$PRUNER SWEEP=$SWEEP benchmarks/reproduce.sh\`"
  echo "Storage: $STORAGE; git $(git rev-parse --short HEAD)$(git diff --quiet || echo ' (with uncommitted changes)'); $(date -u +%F)."
  echo "Machine: $(nproc) cores, $(uname -srm). Versions, seeds and every trial's parameters: report.json."
} > "$OUT/COMMAND.md"
echo "done: $OUT"
