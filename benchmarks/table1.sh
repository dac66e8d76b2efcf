#!/usr/bin/env bash
# Table I on the paper's 15 tasks (issue 15), first pass: the default configuration of every
# method (trial 0 of each study: the zoo's PPO hyperparameters, Table I's n_exp, the measured
# fine-tuning guards), 3 seeds each, with the shipped in-window experts (benchmarks/experts/).
# The Optuna searches of ACP and AP come after it, task by task (SEARCH=1, same trial count).
#
# A task runs only once its expert is shipped (`acpstudy experts`): the others are skipped and
# said so. NP keeps the zoo's hyperparameters (1 trial); where the paper's NP did not reach G_tar
# within 1e6 steps it runs 1 seed (the issue allows it), elsewhere 3.
#
# Resumable on any machine: the studies live in a working copy, runs/table1.db (so that the
# committed file is not modified under the runs, which would mark their provenance "-dirty"), and
# after every study it is copied (sqlite backup, consistent) to the committed
# benchmarks/results/reproduction/studies.db. Started again, the script copies the committed
# storage back if the working copy is missing, and a study that holds its trials is left as it is.
# A stopped run loses at most 5 minutes: the retry of the trial in flight keeps its finished seeds,
# and the seed in flight resumes from its checkpoint in CHECKPOINTS (default: checkpoints/ beside
# the committed storage, so that a fresh machine resumes it too; commit it with the storage). To keep developing in the checkout
# while it runs, run it from a worktree pinned at a commit and checkpoint into the checkout:
#   git worktree add /tmp/t1 HEAD && cd /tmp/t1 && BIN=/work/main/.venv/bin PYTHONPATH=/tmp/t1 \
#     COMMITTED=/work/main/benchmarks/results/reproduction/studies.db benchmarks/table1.sh
#
#   nohup benchmarks/table1.sh > runs/table1.log 2>&1 &
#   TASKS="InvertedPendulum-v5 Reacher-v5" METHODS="acp ap" benchmarks/table1.sh
#
# Settings (environment): TASKS (default: the 15, in Table I's order), METHODS (default: acp ap pirl
# np; the ablations are methods too: acp-no-ext acp-no-res), SWEEPS (tasks of the Fig. 3 sweeps over
# n_rol and n_exp, after the default pass; default none), BUDGET (fine-tuning steps per seed of AP, PIRL, ACP; default 300000, above every n_tot of
# the paper's Table I), NP_BUDGET (default 1000000, the paper's), WORKERS (default 1), SEARCH
# (1: after the default pass, Optuna searches of ACP and AP in studies <task>-<method>-search, so that each
# cell holds TRIALS trials with the default pass; default 0),
# TRIALS (default 8), SEARCH_SEEDS (seeds per search trial, default 3; 1 screens on seed 0 and
# re-evaluates the best on 3 fresh seeds), REEVAL (1: re-evaluate each task's ACP and AP best
# trials after its searches; default 1 when SEARCH_SEEDS < 3, else 0), STARTUP (TPE's random start-up trials in a search, default 4: with TPE's own
# 10, a search of 7 sampled trials would be random sampling throughout), MISS_VALUE (how the searches count a seed that misses G_tar: shortfall, the
# default, ranks misses by how close their best return came, so that a search on a task no
# configuration reaches still learns; budget: every miss the same; the default pass keeps budget), WORK (working storage, default runs/table1.db), COMMITTED (its committed copy),
# CHECKPOINTS (mid-seed checkpoints of fine-tuning), CARRY (1: a search not yet finished takes the
# other method's search's best trial, where that has one, as one of its TRIALS - 1 trials, through
# `acpstudy study enqueue`: ACP's parameters AP has no value of stay at ACP's defaults; default 0),
# LINGER (0: a study's worker leaves once its last trials all run in other queues, `study run
# --no-linger`, so that this queue moves on to its next study instead of idling; default 1, stay to
# retry a trial whose worker dies; with CARRY=1 the next search then takes the other's best so far,
# and REEVAL leaves a search still running elsewhere to the queue that finishes it), NROL_PAPER (1: after the default pass, ACP once
# more with Table I's n_rol, in a study <task>-acp-nrolpaper; the cell is the better of the two and
# states its 2 trials), EVAL_SCREEN (K: screened evaluations, --eval-screen K, on the tasks evaluated
# every 2,000 steps, whose episodes run to 1,000 steps; default off; benchmarks/results/eval_screen/),
# EVAL_SCREEN_Z (Z: with EVAL_SCREEN, on the searches' studies only, --set eval.screen_z=Z: a screened
# evaluation runs in full only if G_tar lies within Z standard errors above the screen's mean;
# default off; benchmarks/results/eval_screen/estimate.md), SEARCH_EVAL_FAR (K: EVAL_FAR on the
# searches' studies only; default off), SEARCH_EVAL_SCREEN (K: EVAL_SCREEN on the searches' studies
# only, for a task whose default passes ran unscreened, as Hopper's ACP did: give it with EVAL_SCREEN=
# empty; default off). They leave the default passes alone: `study run` refuses a changed setting on
# a study that exists, and every SEARCH=1 entry resumes its default pass first.
# EVAL_CONFIRM (K: confirmed crossings, --eval-confirm K, on every task; default off;
# benchmarks/results/confirm/), EVAL_FAR (K: far evaluations, --eval-far-every K x the task's
# eval.every: below half of G_tar the next evaluation is that far away; every task but the two
# pendulums, which jump to G_tar within a few evaluations; default off, since the studies of the
# default pass ran without it; benchmarks/results/eval_far/).
set -euo pipefail
cd "$(dirname "$0")/.."
PAPER="Walker2d-v5 Hopper-v5 Ant-v5 Humanoid-v5 InvertedDoublePendulum-v5 InvertedPendulum-v5 Pusher-v5 \
Reacher-v5 HalfCheetah-v5 Swimmer-v5 HumanoidStandup-v5 FetchPush-v4 FetchPickAndPlace-v4 FetchSlide-v4 FetchReach-v4"
TASKS=${TASKS:-$PAPER}
METHODS=${METHODS:-"acp ap pirl np"}
BUDGET=${BUDGET:-300000}
NP_BUDGET=${NP_BUDGET:-1000000}
EVAL_SCREEN=${EVAL_SCREEN:-}
EVAL_SCREEN_Z=${EVAL_SCREEN_Z:-}
SEARCH_EVAL_SCREEN=${SEARCH_EVAL_SCREEN:-}
SEARCH_EVAL_FAR=${SEARCH_EVAL_FAR:-}
EVAL_CONFIRM=${EVAL_CONFIRM:-}
EVAL_FAR=${EVAL_FAR:-}
WORKERS=${WORKERS:-1}
SEARCH=${SEARCH:-0}
TRIALS=${TRIALS:-8}
SEARCH_SEEDS=${SEARCH_SEEDS:-3}
REEVAL=${REEVAL:-$([ "$SEARCH_SEEDS" -lt 3 ] && echo 1 || echo 0)}
STARTUP=${STARTUP:-4}
MISS_VALUE=${MISS_VALUE:-shortfall}
SWEEPS=${SWEEPS:-}
NROL_PAPER=${NROL_PAPER:-0}
CARRY=${CARRY:-0}
LINGER=${LINGER:-1}
BIN=${BIN:-.venv/bin}
WORK=${WORK:-runs/table1.db}
COMMITTED=${COMMITTED:-benchmarks/results/reproduction/studies.db}
CHECKPOINTS=${CHECKPOINTS:-$(dirname "$COMMITTED")/checkpoints}
STORAGE=sqlite:///$WORK
# tasks whose paper NP did not reach G_tar within 1e6 steps: one NP seed (not Pusher: our NP reaches
# its measured target at 112k, acpstudy/reference/measured_targets.csv; not Swimmer: ours reached
# at 188k on its first seed, so 3 seeds, 2026-12-20; not Walker2d: ours reached at 754k on its
# first seed, so 3 seeds, 2026-12-20; not HalfCheetah: ours reached at 698k on its first seed, so
# 3 seeds, 2026-12-20; not FetchReach: ours reached at 201k on its first seed, so 3 seeds, 2026-12-22)
NP_ONE_SEED=${NP_ONE_SEED:-"Humanoid-v5 FetchPush-v4 FetchPickAndPlace-v4 FetchSlide-v4"}
PPO=ppo.learning_rate,ppo.n_steps,ppo.n_epochs,ppo.clip_range
BC=bc.learning_rate,bc.epochs
mkdir -p runs "$(dirname "$COMMITTED")"
if [ ! -e "$WORK" ] && [ -e "$COMMITTED" ]; then
  cp "$COMMITTED" "$WORK"
  echo "resuming from $COMMITTED"
fi

. benchmarks/copy_storage.sh
checkpoint() { copy_storage "$WORK" "$COMMITTED"; }  # the working storage, copied consistently to the committed file

. benchmarks/table1_flags.sh  # eval_every, eval_flags, search_eval_flags

shipped=$("$BIN/acpstudy" experts --json | "$BIN/python" -c 'import json, sys
print(" ".join(e["task"] for e in json.load(sys.stdin) if e.get("status") == "shipped" and e.get("in_window")))')

study() {  # task method trials budget seeds [extra flags...]
  local task=$1 method=$2 trials=$3 budget=$4 seeds=$5
  shift 5
  echo "== $task $method: $trials trial(s), $seeds seed(s), budget $budget ($(date -u +%FT%TZ))"
  "$BIN/acpstudy" study run --task "$task" --method "$method" --storage "$STORAGE" --workers "$WORKERS" \
    --n-trials "$trials" --budget "$budget" --seeds "$seeds" $(eval_flags "$task") \
    --checkpoints "$CHECKPOINTS" $([ "$LINGER" = 0 ] && echo --no-linger) "$@"
  checkpoint
}

for task in $TASKS; do
  if [[ " $shipped " != *" $task "* ]]; then
    echo "== $task: skipped, no shipped in-window expert (acpstudy experts)"
    continue
  fi
  for method in $METHODS; do
    if [ "$method" = np ]; then
      seeds=3
      [[ " $NP_ONE_SEED " == *" $task "* ]] && seeds=1
      study "$task" np 1 "$NP_BUDGET" "$seeds"
    else
      study "$task" "$method" 1 "$BUDGET" 3
    fi
  done
done
if [ "$NROL_PAPER" = 1 ]; then  # ACP once more with Table I's own n_rol (the default pass rolls out 1,000 steps)
  for task in $TASKS; do
    [[ " $shipped " == *" $task "* ]] || continue
    n_rol=$("$BIN/python" -c 'import sys; from acpstudy.tasks import paper_table
print(int(paper_table()[sys.argv[1].rsplit("-v", 1)[0]]["acp_rol"]))' "$task")
    study "$task" acp 1 "$BUDGET" 3 --study "$task-acp-nrolpaper" --fix "n_rol=$n_rol"
  done
fi
for task in $SWEEPS; do  # Fig. 3: n_rol (ACP) and n_exp (AP, the BC policy's step-0 return) on the grids
  [[ " $shipped " == *" $task "* ]] || continue
  for over in n_rol n_exp; do
    echo "== $task sweep over $over ($(date -u +%FT%TZ))"
    # n_exp: the BC policy's step-0 return, the sweep's own budget of 1 step (BUDGET would run AP to G_tar)
    budget=(--budget "$BUDGET")
    [ "$over" = n_exp ] && budget=()
    "$BIN/acpstudy" study sweep --task "$task" --over "$over" --storage "$STORAGE" --workers "$WORKERS" \
      "${budget[@]}" $(eval_flags "$task")
    checkpoint
  done
done
[ "$SEARCH" = 1 ] || exit 0
# The searches, same trial count for the methods compared. A study's space cannot change, so each
# search is a study of its own, <task>-<method>-search, beside the default pass's: TRIALS - 1
# sampled trials (the default pass is the cell's first), TPE with the median pruner, its first
# STARTUP trials random; the export takes the better of the two and counts the trials of both.
# --update: a search begun with other sampler options (before STARTUP existed, TPE's 10) takes these.
SEARCH_FLAGS=(--no-default-trial --sampler tpe --sampler-option "n_startup_trials=$STARTUP" --pruner median
  --miss-value "$MISS_VALUE" --update)
# SEARCH_SEEDS=1 screens: each trial runs seed 0 only (a third of the cost), and the best trial of
# each tuning study of the cell is then re-evaluated on 3 fresh seeds (1000-1002), which the cell
# takes; a one-seed trial is never a cell before that (acpstudy.reports.collect._rank).
count() {  # count $1 (finished, running, ...) of study $2 (0 if it does not exist)
  "$BIN/acpstudy" study list --storage "$STORAGE" --json | "$BIN/python" -c 'import json, sys
print(next((s[sys.argv[1]] for s in json.load(sys.stdin) if s["name"] == sys.argv[2]), 0))' "$1" "$2"
}
finished() { count finished "$1"; }  # the finished trials of study $1
carry() {  # CARRY=1: study $1 (run to $3 trials) takes study $2's best trial, once (a point it holds is not enqueued twice)
  [ "$CARRY" = 1 ] && [ "$(finished "$2")" -gt 0 ] && [ "$(finished "$1")" -lt "$3" ] || return 0
  # (finished counts pruned trials, a best needs a COMPLETE one: the enqueue then says so, one line)
  # --once: a queue that carried the other's best so far (LINGER=0) does not carry a later best too
  "$BIN/acpstudy" study enqueue --study "$1" --from "$2" --storage "$STORAGE" --once || echo "== $1: nothing carried from $2"
}
for task in $TASKS; do
  [[ " $shipped " == *" $task "* ]] || continue
  for method in acp ap; do
    search="$PPO,$BC" other=acp
    [ "$method" = acp ] && search="$PPO,$BC,critic.learning_rate,n_rol,tau" other=ap
    flags=(--study "$task-$method-search" "${SEARCH_FLAGS[@]}" --search "$search")
    flags+=($(search_eval_flags "$task"))
    if [ "$CARRY" = 1 ]; then  # the study first, so that it can take the other search's best before its workers start
      "$BIN/acpstudy" study create --task "$task" --method "$method" --storage "$STORAGE" --budget "$BUDGET" \
        --seeds "$SEARCH_SEEDS" $(eval_flags "$task") "${flags[@]}" > /dev/null
      carry "$task-$method-search" "$task-$other-search" "$((TRIALS - 1))"
    fi
    study "$task" "$method" "$((TRIALS - 1))" "$BUDGET" "$SEARCH_SEEDS" "${flags[@]}"
  done
  if [ "$REEVAL" = 1 ]; then
    # With LINGER=0 this queue gets here while another may still run a search's last trial: that
    # method's re-evaluation is left to the queue that finishes it (its best may still change).
    methods=() names=()
    for method in acp ap; do
      if [ "$(count running "$task-$method-search")" -gt 0 ]; then
        echo "== $task $method: its search still runs elsewhere; the queue that finishes it re-evaluates it"
      else
        methods+=(--reeval-method "$method") names+=("$method")
      fi
    done
    [ ${#methods[@]} -gt 0 ] || continue
    echo "== $task: re-evaluating the best trials of ${names[*]} on fresh seeds ($(date -u +%FT%TZ))"
    scratch=$(mktemp -d)  # the export's tables of this one task; the committed ones come from the wrap-up
    # Two queues on one storage may both reach this: the one that plans a re-evaluation study the
    # other just created resumes it, and each claims a study before its worker starts and starts
    # first one nobody claimed or runs (acpstudy/reports/reeval.py), so the two share the step and
    # no study gets a second trial. (2026-12-22: the second queue's creation of the same study
    # failed, DuplicatedStudyError, and ended its task entry; without claims the second queue's
    # workers waited on the first's, and two asking at once gave a study two trials.) Their seeds
    # checkpoint into CHECKPOINTS like the studies' (before 2026-12-23: into the artifact folder the
    # study recorded, another machine's path, so that a stopped seed restarted from its first step).
    "$BIN/acpstudy" export --storage "$STORAGE" --task "$task" "${methods[@]}" \
      --workers "$WORKERS" --checkpoints "$CHECKPOINTS" --no-dashboard --out "$scratch" > /dev/null
    rm -rf "$scratch"
    checkpoint
  fi
done
