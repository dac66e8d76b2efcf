#!/usr/bin/env bash
# Table I of the paper reproduced with tuned studies (issue 6): for each task, an Optuna study of
# NP, AP, PIRL and ACP (3 seeds per trial, trial 0 the default configuration), then ACP's two
# ablations run with ACP's best parameters and one switch turned off, then `acpstudy export`,
# which re-runs each study's best trial on 3 fresh seeds (1000-1002) and writes Table I, the
# ablations, the sweeps and the figures; and the rollout sweep (Fig. 3b) on the first task.
#
# The studies search a small space (SEARCH_* below): few trials search it better than the full
# one, and n_exp stays at Table I's value, as in the paper ("n_exp is fixed for all pretraining
# approaches"). Everything else keeps the zoo's tuned hyperparameters.
#
# Everything resumes: the studies live in $STORAGE, a study that already holds its trials is left
# as it is, and stored re-evaluations are reused. Run it in the background:
#
#   nohup benchmarks/reproduce.sh > reproduce.log 2>&1 &
#   TASKS="InvertedPendulum-v5" TRIALS=12 benchmarks/reproduce.sh     # one task, fewer trials
#
# Settings (environment): TASKS, METHODS (default np ap pirl acp), ABLATIONS (default acp-no-ext
# acp-no-res; empty: none), TRIALS (finished trials per study, default 20), NP_TRIALS (default
# $TRIALS; 1 keeps NP at the zoo's hyperparameters), WORKERS (default 2), STORAGE (default
# sqlite:///runs/reproduction.db), OUT (default benchmarks/results/reproduction-5tasks), SWEEP (1: the
# n_rol sweep on the first task; default 1), EXPORT (1: export at the end; default 1), BUDGET
# (fine-tuning steps per seed, default 1000000), PRUNER (default none; median cuts trials whose
# learning curve trails the others'), CONFIG (a study config file every study reads, e.g. its
# sampler_options and pruner_options; see benchmarks/reproduce-short.yaml), EXTRA (more flags for
# every study, e.g. "--fix obs_min_std=0.1").
set -euo pipefail
cd "$(dirname "$0")/.."
TASKS=${TASKS:-"InvertedPendulum-v5 InvertedDoublePendulum-v5 Hopper-v5 Reacher-v5 FetchReach-v4"}
METHODS=${METHODS:-"np ap pirl acp"}
ABLATIONS=${ABLATIONS-"acp-no-ext acp-no-res"}
TRIALS=${TRIALS:-20}
NP_TRIALS=${NP_TRIALS:-$TRIALS}
WORKERS=${WORKERS:-2}
STORAGE=${STORAGE:-sqlite:///runs/reproduction.db}
OUT=${OUT:-benchmarks/results/reproduction-5tasks}
SWEEP=${SWEEP:-1}
EXPORT=${EXPORT:-1}
BUDGET=${BUDGET:-1000000}
PRUNER=${PRUNER:-none}
CONFIG=${CONFIG:-}
EXTRA=${EXTRA:-}
BIN=${BIN:-.venv/bin}
PPO=ppo.learning_rate,ppo.n_steps,ppo.n_epochs,ppo.clip_range
BC=bc.learning_rate,bc.epochs
SEARCH_np=$PPO
SEARCH_ap=$PPO,$BC
SEARCH_pirl=$PPO,$BC,pirl_threshold
SEARCH_acp=$PPO,$BC,critic.learning_rate,n_rol,tau
SEARCH_acp_no_res=$SEARCH_acp
SEARCH_acp_no_ext=$PPO,$BC,critic.learning_rate,n_rol  # no extended step limit: no tau
mkdir -p runs "$OUT"

study() {  # task method trials [extra flags...]
  local task=$1 method=$2 trials=$3
  shift 3
  echo "== $task $method: $trials trials, $WORKERS workers ($(date -u +%FT%TZ))"
  "$BIN/acpstudy" study run --task "$task" --method "$method" --storage "$STORAGE" \
    --workers "$WORKERS" --n-trials "$trials" --budget "$BUDGET" --pruner "$PRUNER" ${CONFIG:+--config "$CONFIG"} $EXTRA "$@"
}

for task in $TASKS; do
  for method in $METHODS; do
    search=SEARCH_${method//-/_}
    trials=$TRIALS
    [ "$method" = np ] && trials=$NP_TRIALS
    study "$task" "$method" "$trials" --search "${!search}"
  done
  # The ablations: ACP's best parameters, the extended step limit or the residual actor off.
  if [ -n "$ABLATIONS" ]; then
    mapfile -t fix < <("$BIN/acpstudy" study status --study "$task-acp" --storage "$STORAGE" --json |
      "$BIN/python" -c 'import json, sys
best = json.load(sys.stdin)["best"] or sys.exit("no finished ACP trial to ablate")
for name, value in best["params"].items():
    if name != "tau_fraction":  # a record of how tau was sampled; tau itself is fixed
        print(f"--fix={name}={value}")')
    for method in $ABLATIONS; do  # every searched dimension fixed: one trial, ACP's best
      search=SEARCH_${method//-/_}
      study "$task" "$method" 1 --search "${!search}" "${fix[@]}"
    done
  fi
done
if [ "$SWEEP" = 1 ]; then
  first=${TASKS%% *}
  echo "== $first: rollout sweep ($(date -u +%FT%TZ))"
  "$BIN/acpstudy" study sweep --task "$first" --over n_rol --storage "$STORAGE" --workers "$WORKERS"
fi
[ "$EXPORT" = 1 ] || exit 0
echo "== export ($(date -u +%FT%TZ))"
"$BIN/acpstudy" export --storage "$STORAGE" --out "$OUT" --workers "$WORKERS"
{
  echo "# How these results were made"
  echo
  echo "Command: \`TASKS=\"$TASKS\" METHODS=\"$METHODS\" ABLATIONS=\"$ABLATIONS\" TRIALS=$TRIALS NP_TRIALS=$NP_TRIALS WORKERS=$WORKERS BUDGET=$BUDGET PRUNER=$PRUNER CONFIG=$CONFIG EXTRA=\"$EXTRA\" SWEEP=$SWEEP benchmarks/reproduce.sh\`"
  echo "Storage: $STORAGE; git $(git rev-parse --short HEAD)$(git diff --quiet || echo ' (with uncommitted changes)'); $(date -u +%F)."
  echo "Machine: $(nproc) cores, $(uname -srm). Versions, seeds and every trial's parameters: report.json."
} > "$OUT/COMMAND.md"
echo "done: $OUT"
