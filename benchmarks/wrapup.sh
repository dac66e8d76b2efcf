#!/usr/bin/env bash
# The reproduction's wrap-up (issue 15): every report under benchmarks/results/reproduction/ (and
# the n_rol-paper variant's) regenerated from the committed storage, in the order they read each
# other, with no run and no re-evaluation.
#
#   benchmarks/wrapup.sh                    # the reports, from benchmarks/results/reproduction/studies.db
#   benchmarks/wrapup.sh --snapshot runs/table1.db   # first the working storage into the committed file
#
# --snapshot WORK copies the queues' working storage (runs/table1.db, COMMANDS.md) into the committed
# studies.db first: sqlite's backup into a new file, then a rename (benchmarks/copy_storage.sh), so
# the committed file holds every finished trial with no -wal beside it, and a copy stopped half way
# leaves the old one whole. Until the thirty-seventh session these steps were typed one by one
# from COMMANDS.md each session, and a step left out left its report a session behind.
#
# Steps (each prints "[i/N] name", then its time): export (table1.csv/.md, report.json, the
# figures), study_cost (cost.md), acp_vs_ap (from table1.csv), readme_tables (the README's copies
# of table1.md and acp_vs_ap.md), curve_noise, above_paper, seed_sets, variant (nrolpaper). A step
# that fails stops the wrap-up with a one-line error naming it; the reports before it are new, the
# ones after it as they were. Settings (environment): BIN (default .venv/bin), DB (the committed
# storage, default benchmarks/results/reproduction/studies.db), OUT (default its folder), REPLAY
# (the critic-replay storage acp_vs_ap reads, default benchmarks/results/critic_replay/studies.db).
set -euo pipefail
cd "$(dirname "$0")/.."
snapshot=
while [ $# -gt 0 ]; do
  case $1 in
    --snapshot) [ $# -ge 2 ] || { echo "wrapup: --snapshot needs the working storage's path" >&2; exit 2; }
                snapshot=$2; shift 2 ;;
    *) echo "wrapup: unknown argument $1 (usage: benchmarks/wrapup.sh [--snapshot WORK])" >&2; exit 2 ;;
  esac
done
BIN=${BIN:-.venv/bin}
DB=${DB:-benchmarks/results/reproduction/studies.db}
OUT=${OUT:-$(dirname "$DB")}
REPLAY=${REPLAY:-benchmarks/results/critic_replay/studies.db}
# shellcheck source=copy_storage.sh
. benchmarks/copy_storage.sh
if [ -n "$snapshot" ]; then
  [ -f "$snapshot" ] || { echo "wrapup: no working storage at $snapshot" >&2; exit 2; }
  echo "wrapup: $snapshot -> $DB"
  copy_storage "$snapshot" "$DB"
fi
[ -f "$DB" ] || { echo "wrapup: no storage at $DB" >&2; exit 2; }
url=sqlite:///$DB
tasks=$("$BIN/python" -c "from acpstudy.tasks import PAPER_TASKS; print(' '.join('--task ' + t for t in PAPER_TASKS))")
steps=(export study_cost acp_vs_ap readme_tables curve_noise above_paper seed_sets variant)
step() {
  case $1 in
    # shellcheck disable=SC2086  # the --task list splits on purpose
    export) "$BIN/acpstudy" export --storage "$url" --out "$OUT" --no-reeval --no-dashboard --paper-tasks $tasks ;;
    study_cost) "$BIN/python" benchmarks/study_cost.py --storage "$url" --checkpoints "$OUT/checkpoints" \
      --out "$OUT/cost.md" ;;
    acp_vs_ap) "$BIN/python" benchmarks/acp_vs_ap.py --table "$OUT/table1.csv" --out "$OUT/acp_vs_ap.md" \
      --figure "$OUT/figures/acp-vs-ap.png" --replay "sqlite:///$REPLAY" ;;
    readme_tables) "$BIN/python" benchmarks/readme_tables.py "$OUT/README.md" ;;
    curve_noise) "$BIN/python" benchmarks/curve_noise.py --storage "$url" --out "$OUT/curve_noise.md" ;;
    above_paper) "$BIN/python" benchmarks/above_paper.py --storage "$url" --out "$OUT/above_paper.md" \
      --figure "$OUT/figures/above-paper" ;;
    seed_sets) "$BIN/python" benchmarks/seed_sets.py --storage "$url" --out "$OUT/seed_sets.md" \
      --figure "$OUT/figures/seed-sets" ;;
    variant) "$BIN/python" benchmarks/variant.py --default "$url" --variant "$url" --suffix nrolpaper \
      --out benchmarks/results/nrol_paper/variant.md --figure benchmarks/results/nrol_paper/curves.png ;;
  esac
}
for i in "${!steps[@]}"; do
  name=${steps[$i]}
  echo "[$((i + 1))/${#steps[@]}] $name"
  start=$SECONDS
  rc=0
  step "$name" || rc=$?
  if [ "$rc" -ne 0 ]; then
    echo "wrapup: step $name failed (rc $rc); the reports before it are new, those after it as they were" >&2
    exit "$rc"
  fi
  echo "[$((i + 1))/${#steps[@]}] $name: $((SECONDS - start)) s"
done
