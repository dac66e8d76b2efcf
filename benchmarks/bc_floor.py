"""Where BC starts with and without a floor on the demonstration statistics' std (issue 15, item 4).

BC and fine-tuning normalise observations with the mean and std of the demonstrations. A dimension
that Table I's few demonstration steps hold constant (Pusher's object, which its one episode never
moves) gets std 0, so in every other episode it sits at the clip (±10), where the cloned actor was
never trained. This runs AP with a fine-tuning budget of 1 step (`acpstudy run --budget 1`: the
demonstrations, BC, and the step-0 evaluation of 30 episodes) per task, floor and seed, and tables
the BC policy's step-0 return, mean and per seed, normalised (R - R_0) / (G_tar - R_0) with the
expert window's R_0 (the better of random and zero actions). Runs whose JSON exists in --work are not run again.

    .venv/bin/python benchmarks/bc_floor.py --tasks Pusher-v5 HumanoidStandup-v5 Humanoid-v5 \\
        --floors 0 0.1 --work benchmarks/results/pusher_diagnosis/bc_floor \\
        --out benchmarks/results/pusher_diagnosis/bc_floor.md
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

from acpstudy.experts.targets import expert_window
from acpstudy.provenance import collect_provenance
from acpstudy.tasks import get_task


def run(task: str, floor: float, seed: int, work: Path) -> dict[str, object]:
    path = work / f"{task}-ap-floor{floor:g}-seed{seed}.json"
    if not path.is_file():
        cmd = [str(Path(sys.executable).parent / "acpstudy"), "run", "--task", task, "--method", "ap", "--seed",
               str(seed), "--budget", "1", "--json", "--no-progress", "--set", f"obs_min_std={floor:g}"]
        env = {**os.environ, "OMP_NUM_THREADS": "1", "ACPSTUDY_TORCH_THREADS": "1"}
        out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env).stdout
        tmp = path.with_suffix(".tmp")
        tmp.write_text(out)
        tmp.replace(path)
    result: dict[str, object] = json.loads(path.read_text())
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", required=True)
    parser.add_argument("--floors", nargs="+", type=float, default=[0.0, 0.1])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--work", type=Path, required=True, help="folder of the runs' JSON records")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    lines = ["BC's step-0 return (AP, 30 evaluation episodes) by the floor of the demonstration statistics' std "
             "(`obs_min_std`); normalised (R - R_0) / (G_tar - R_0), R_0 the expert window's. Command: see "
             "`benchmarks/bc_floor.py`; records in the folder beside this file.", "",
             "| task | n_exp | floor | step-0 return per seed | mean | normalised |", "|---|---:|---:|---|---:|---:|"]
    for task_id in args.tasks:
        task = get_task(task_id)
        window = expert_window(task)  # R_0 as the expert window's
        for floor in args.floors:
            results = [run(task_id, floor, seed, args.work) for seed in args.seeds]
            returns = [float(r["pretrained_return"]) for r in results]  # type: ignore[arg-type]
            mean = sum(returns) / len(returns)
            norm = window.normalise(mean)
            print(f"{task_id} floor {floor:g}: {mean:.1f} ({norm:.2f})", flush=True)
            lines.append(f"| {task_id} | {results[0]['n_exp']} | {floor:g} | {' / '.join(f'{x:.1f}' for x in returns)} "
                         f"| {mean:.1f} | {norm:.2f} |")
    prov = collect_provenance()
    lines += ["", f"Seeds {', '.join(map(str, args.seeds))}; git {prov.git_revision}, "
              f"CPU {prov.cpu}; torch {prov.versions.get('torch')}."]
    args.out.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
