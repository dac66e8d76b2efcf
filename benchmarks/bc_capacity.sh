#!/usr/bin/env bash
# BC's step-0 return against the actor's width and BC's epochs (issue 15, item 4: why BC starts far
# below the expert on Walker2d and Hopper). Each point is `acpstudy run --method ap --budget 1`: the
# shipped expert's demonstrations, BC, and the BC policy's evaluation (10 deterministic episodes),
# then one PPO rollout that is not looked at. Results: one JSON per run (acpstudy run --json:
# config, seed, versions, git revision) in OUT, and OUT/summary.md.
#
#   benchmarks/bc_capacity.sh                       # the grid of benchmarks/results/bc_capacity/
#   OUT=runs/bc POINTS="Hopper-v5:10000:64,64:200" SEEDS="0 1 2" benchmarks/bc_capacity.sh
#
# POINTS: task:n_exp:ppo.net_pi:bc.epochs ("table" = Table I's n_exp); SEEDS (default 0 1).
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-.venv/bin}
OUT=${OUT:-benchmarks/results/bc_capacity/runs}
SEEDS=${SEEDS:-"0 1"}
POINTS=${POINTS:-"Walker2d-v5:table:64,64:200 Walker2d-v5:table:64,64:1000 Walker2d-v5:table:256,256:200 \
Walker2d-v5:table:256,256:1000 Walker2d-v5:10000:64,64:200 Walker2d-v5:10000:64,64:1000 Walker2d-v5:10000:256,256:200 \
Hopper-v5:table:64,64:200 Hopper-v5:table:64,64:1000 Hopper-v5:table:256,256:200 Hopper-v5:table:256,256:1000"}
mkdir -p "$OUT"
for point in $POINTS; do
  IFS=: read -r task nexp net epochs <<< "$point"
  extra=()
  [ "$nexp" != table ] && extra=(--n-exp "$nexp")
  for seed in $SEEDS; do
    out="$OUT/$task-$nexp-$net-$epochs.json.$seed"
    [ -s "$out" ] && continue  # resumable: a finished run is kept
    echo "$(date -u +%FT%TZ) $task n_exp=$nexp net=$net epochs=$epochs seed=$seed"
    OMP_NUM_THREADS=1 "$BIN/acpstudy" run --task "$task" --method ap --seed "$seed" --budget 1 --eval-episodes 10 \
      --no-progress --json --set "ppo.net_pi=$net" --set "bc.epochs=$epochs" "${extra[@]}" > "$out.tmp"
    mv "$out.tmp" "$out"
  done
done
"$BIN/python" - "$OUT" <<'EOF'
import collections, json, pathlib, statistics, sys
out = pathlib.Path(sys.argv[1])
rows = collections.defaultdict(list)
for f in sorted(out.glob("*.json.*")):
    d = json.loads(f.read_text())
    net = ",".join(str(w) for w in d["config"]["ppo"]["net_pi"])
    rows[(d["env_id"], d["n_exp"], net, d["config"]["bc"]["epochs"])].append(d)
lines = ["| task | n_exp | actor | BC epochs | step-0 return per seed | mean | BC training loss | BC seconds |",
         "|---|---:|---|---:|---|---:|---:|---:|"]
for (task, n_exp, net, epochs), ds in sorted(rows.items()):
    ds.sort(key=lambda d: d["seed"])
    rets = [d["pretrained_return"] for d in ds]
    lines.append(f"| {task} | {n_exp:,} | {net} | {epochs} | {' / '.join(f'{r:.0f}' for r in rets)} | "
                 f"{statistics.fmean(rets):.0f} | {statistics.fmean(d['bc']['final_loss'] for d in ds):.4f} | "
                 f"{statistics.fmean(d['wall_seconds']['bc'] for d in ds):.0f} |")
(out.parent / "summary.md").write_text("\n".join(lines) + "\n")
print("\n".join(lines))
EOF
