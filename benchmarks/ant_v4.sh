#!/usr/bin/env bash
# Ant on the task its G_tar was measured on (issue 15, the Ant row): Ant-v5's G_tar, 1,327, is the
# zoo's PPO score on Ant-v3, whose contact forces were all zeros under MuJoCo >= 2 and which v4
# dropped from the observation and the reward (benchmarks/results/ant_diagnosis/: the zoo's recipe
# in Stable-Baselines3 alone reaches it on v5 only with those two terms undone). Gymnasium still
# ships Ant-v4, so it runs as a task outside the registry (--target, --r-max): the same G_tar,
# r_max, n_exp, PPO recipe (rl_zoo3's Ant entry, matched by name), guards and evaluation flags as
# Ant-v5's default pass in benchmarks/table1.sh, its expert trained into the bank by the same rule
# (c = 0.65, w = 0.1; PPO, the task's zoo algorithm outside the registry).
#
#   nohup benchmarks/ant_v4.sh > runs/ant_v4.log 2>&1 &
#
# Resumable like table1.sh: the studies live in WORK (default runs/table1.db, beside Table I's;
# the export's --paper-tasks leaves them out of Table I) and are copied to COMMITTED after each
# study; a stopped seed resumes from CHECKPOINTS. METHODS (default: acp ap np pirl), NP_SEEDS
# (default 1: NP runs 1e6 steps), BUDGET (default 300000), BIN.
set -euo pipefail
cd "$(dirname "$0")/.."
. benchmarks/copy_storage.sh
BIN=${BIN:-.venv/bin}
WORK=${WORK:-runs/table1.db}
COMMITTED=${COMMITTED:-benchmarks/results/reproduction/studies.db}
CHECKPOINTS=${CHECKPOINTS:-$(dirname "$COMMITTED")/checkpoints}
METHODS=${METHODS:-"acp ap np pirl"}
NP_SEEDS=${NP_SEEDS:-1}
BUDGET=${BUDGET:-300000}
TASK=(--task Ant-v4 --target 1327.158 --r-max 10)
mkdir -p runs
if [ ! -e "$WORK" ] && [ -e "$COMMITTED" ]; then cp "$COMMITTED" "$WORK"; echo "resuming from $COMMITTED"; fi
echo "== Ant-v4 expert ($(date -u +%FT%TZ))"
"$BIN/acpstudy" experts train "${TASK[@]}"  # resumes a stopped training; a shipped expert returns at once
for method in $METHODS; do
  seeds=3 budget=$BUDGET
  [ "$method" = np ] && seeds=$NP_SEEDS budget=1000000
  echo "== Ant-v4 $method: $seeds seed(s), budget $budget ($(date -u +%FT%TZ))"
  "$BIN/acpstudy" study run "${TASK[@]}" --method "$method" --storage "sqlite:///$WORK" --workers 1 \
    --n-trials 1 --budget "$budget" --seeds "$seeds" --eval-every 2000 --eval-screen 5 --checkpoints "$CHECKPOINTS"
  copy_storage "$WORK" "$COMMITTED"
done
