#!/usr/bin/env bash
# The same task, the same default pass, an expert of another algorithm (issue 15, item 4): does
# ACP miss G_tar because of its expert's algorithm? Table I's experts are the zoo's best algorithm
# per task (TD3 on Walker2d, TQC on Hopper, HalfCheetah, Humanoid and the Fetch tasks, SAC on Ant
# and Pusher); ACP reached G_tar within 300k steps on 4 of the 5 tasks with a PPO expert and on 2
# of the 10 with an off-policy one, where the task's difficulty goes with the algorithm. Here one
# task gets an expert of ALGO (default ppo, the fine-tuner's own family), trained by the same rule
# (c = 0.65, w = 0.1, the zoo's recipe of ALGO for the task) into a bank of its own (BANK, default
# benchmarks/experts-ALGO), and METHODS run with Table I's default-pass settings of the task
# (benchmarks/table1.sh: 3 seeds, BUDGET fine-tuning steps, evaluations every EVAL_EVERY steps
# screened on EVAL_SCREEN episodes) in a storage of their own (COMMITTED, default
# benchmarks/results/expert_algo/studies.db): Table I takes a cell from every tuning study of a
# task and method, and its methods must share one expert.
#
#   nohup benchmarks/expert_algo.sh > runs/expert_algo.log 2>&1 &
#
# Resumable like table1.sh: WORK (default runs/expert_algo.db) is copied to COMMITTED after each study,
# a stopped seed resumes from CHECKPOINTS, a stopped expert training from its snapshot in BANK.
set -euo pipefail
cd "$(dirname "$0")/.."
. benchmarks/copy_storage.sh
BIN=${BIN:-.venv/bin}
TASK=${TASK:-Walker2d-v5}
ALGO=${ALGO:-ppo}
BANK=${BANK:-benchmarks/experts-$ALGO}
WORK=${WORK:-runs/expert_algo.db}
COMMITTED=${COMMITTED:-benchmarks/results/expert_algo/studies.db}
CHECKPOINTS=${CHECKPOINTS:-$(dirname "$COMMITTED")/checkpoints}
METHODS=${METHODS:-"acp ap"}
BUDGET=${BUDGET:-300000}
EVAL_EVERY=${EVAL_EVERY:-2000}
EVAL_SCREEN=${EVAL_SCREEN:-5}
mkdir -p runs "$(dirname "$COMMITTED")"
if [ ! -e "$WORK" ] && [ -e "$COMMITTED" ]; then cp "$COMMITTED" "$WORK"; echo "resuming from $COMMITTED"; fi
export ACPSTUDY_EXPERT_BANK=$BANK  # the studies take the expert whose recipe (--set expert.algo) matches
echo "== $TASK $ALGO expert into $BANK ($(date -u +%FT%TZ))"
"$BIN/acpstudy" experts train --task "$TASK" --algo "$ALGO" --bank "$BANK"
for method in $METHODS; do
  echo "== $TASK $method with the $ALGO expert: 3 seeds, budget $BUDGET ($(date -u +%FT%TZ))"
  "$BIN/acpstudy" study run --task "$TASK" --method "$method" \
    --set "expert.algo=$ALGO" --storage "sqlite:///$WORK" --workers 1 --n-trials 1 --budget "$BUDGET" \
    --seeds 3 --eval-every "$EVAL_EVERY" --eval-screen "$EVAL_SCREEN" --checkpoints "$CHECKPOINTS"
  copy_storage "$WORK" "$COMMITTED"
done
