"""n_rol = auto and n_exp = auto against the best fixed values of the Fig. 3 sweeps (issue 16, item 3).

Two parts, each resumable:

* ``run``: ACP with ``n_rol=auto`` (n_exp at the task's default), with ``n_exp=auto`` (n_rol at
  its default, 1,000) and with both, seeds 0, 1, 2, everything else at its default and the same
  fine-tuning budget as the task's sweeps. Runs one after another in this process (torch on one
  thread); each finished run is appended at once to ``<out>/runs.jsonl`` and skipped when the
  script starts again.
* ``report``: reads the sweeps from the storage (``acpstudy study sweep --method acp --over
  n_rol|n_exp``, 3 seeds per grid value) and the auto runs, and writes ``<out>/table.md``,
  ``<out>/table.json`` and one figure per task (``<out>/figures/``): mean n_tot per grid value,
  the best fixed value, and where the automatic choices land.

n_tot is the objective's value: a seed that misses G_tar within the budget counts
n_exp + n_rol + budget (``acpstudy.objectives.penalised_n_tot``), in the sweeps and the auto runs
alike.

Usage (the committed results came from exactly the commands in ``COMMANDS.md``):

    .venv/bin/python benchmarks/auto_sizes.py run --out benchmarks/results/auto_sizes \\
        --task InvertedPendulum-v5=100000 --task InvertedDoublePendulum-v5=60000
    .venv/bin/python benchmarks/auto_sizes.py report --out benchmarks/results/auto_sizes \\
        --storage sqlite:///benchmarks/results/auto_sizes/studies.db
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import statistics
import sys
from pathlib import Path
from typing import Any

MODES = {  # name -> the parameters it sets
    "auto n_rol": {"n_rol": "auto"},
    "auto n_exp": {"n_exp": "auto"},
    "auto both": {"n_rol": "auto", "n_exp": "auto"},
    "fixed": {},  # the sizes given with --set (the sweeps' best, re-run on fresh seeds)
}
SWEEP_SEEDS = (0, 1, 2)  #: the sweeps' seeds; runs on other seeds are the fresh-seed check
_KEEP = ("env_id", "method", "seed", "n_exp", "n_rol", "n_fro", "n_fine", "n_tot", "reached", "target",
         "final_return", "pretrained_return", "eval_steps", "t_ext", "wall_seconds", "seeds", "provenance", "auto")


def _tasks(items: list[str]) -> dict[str, int]:
    out = {}
    for item in items:
        task, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"auto_sizes.py: error: --task needs TASK=BUDGET, got {item!r}")
        out[task] = int(float(value))
    return out


def _read(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.exists() else []


def variant(mode: str, params: dict[str, Any]) -> str:
    """A run's label: its mode, and the parameters set beside it (``auto n_rol, auto.tolerance=0.3``)."""
    return ", ".join([mode, *(f"{k}={v}" for k, v in sorted(params.items()))])


def _planned(mode: str, params: dict[str, str]) -> str:
    """The label a run of ``mode`` with ``params`` will get (:func:`run_label`)."""
    from dataclasses import asdict

    from acpstudy.auto_config import AutoConfig
    from acpstudy.params import convert, lookup

    defaults = asdict(AutoConfig())
    kept = {k: v for k, v in params.items()
            if not (k.startswith("auto.") and convert(lookup(k), v) == defaults[k.split(".", 1)[1]])}
    return variant(mode, kept)


def run_label(row: dict[str, Any]) -> str:
    """The label of a recorded run, relative to today's defaults: its mode, the parameters it set,
    and every ``auto.*`` value its recorded config holds that is no longer the default (a run
    made before a default changed keeps what it ran with)."""
    from dataclasses import asdict

    from acpstudy.auto_config import AutoConfig

    params = {k: v for k, v in row.get("params", {}).items()
              if k not in MODES[row["mode"]] and not k.startswith("auto.")}
    defaults = asdict(AutoConfig())
    for kind, report in (row.get("auto") or {}).items():
        # the other size's settings do not apply
        other = ("rol_", "skip_if_reached") if kind == "n_exp" else ("exp_",)
        for name, value in report["config"].items():
            if value != defaults[name] and not name.startswith(other):
                params[f"auto.{name}"] = value
    return variant(row["mode"], params)


def run(out: Path, tasks: dict[str, int], seeds: list[int], modes: list[str], params: dict[str, str]) -> None:
    from acpstudy.objectives.objective import penalised_n_tot
    from acpstudy.params import make_config
    from acpstudy.pipelines import run_pipeline
    from acpstudy.tasks import get_task

    out.mkdir(parents=True, exist_ok=True)
    path = out / "runs.jsonl"
    done = {(r["env_id"], run_label(r), r["seed"]) for r in _read(path)}
    todo = [(t, m, s) for t in tasks for m in modes for s in seeds if (t, _planned(m, params), s) not in done]
    for i, (task_id, mode, seed) in enumerate(todo, 1):
        config = make_config(get_task(task_id), "acp", seed=seed,
                             params={"budget": tasks[task_id], **MODES[mode], **params})
        result = run_pipeline(config)
        row = {k: result.to_dict()[k] for k in _KEEP}
        row.update(mode=mode, variant=_planned(mode, params), budget=config.budget,
                   value=penalised_n_tot(result, config.budget), params={**MODES[mode], **params},
                   command=shlex.join([sys.executable, *sys.argv]))
        with path.open("a") as f:
            f.write(json.dumps(row) + "\n")
        print(f"[{i}/{len(todo)}] {task_id} {row['variant']} seed {seed}: n_tot {row['value']:,} "
              f"(n_exp {row['n_exp']:,}, n_rol {row['n_rol']:,}, reached {row['reached']})", flush=True)


def _hit(r: dict[str, Any]) -> bool:
    """Reached G_tar within the budget (a run may reach it on the update that crosses the budget:
    then it counts as missed, as in the objective)."""
    return bool(r["reached"]) and r.get("value", r["n_tot"]) == r["n_tot"]


def _mean(values: list[float]) -> float:
    return statistics.fmean(values) if values else math.nan


def _k(v: float) -> str:
    return "–" if not math.isfinite(v) else f"{v / 1000:.2f}k"


def report(out: Path, storage: str) -> None:
    from acpstudy.reports.collect import collect

    collection = collect(storage)
    everything = [{**r, "variant": run_label(r)} for r in _read(out / "runs.jsonl")]
    runs = [r for r in everything if r["seed"] in SWEEP_SEEDS]
    tasks = sorted({r["env_id"] for r in runs} | {s.task for s in collection.sweeps})
    table: list[dict[str, Any]] = []
    lines = [
        "# n_rol = auto and n_exp = auto against the sweeps' best fixed values",
        "",
        "Generated by `benchmarks/auto_sizes.py report` from the sweeps in `studies.db` and the auto runs in",
        "`runs.jsonl` (commands: `COMMANDS.md`). ACP, seeds 0, 1, 2, every other parameter at its default; mean",
        "n_tot over the seeds, a seed that missed G_tar within the budget counted as n_exp + n_rol + budget",
        "(`*`). The sweep column lists mean n_tot per grid value; `best fixed` is its minimum. `auto` rows give",
        "the sizes the rule chose per seed and the n_tot they led to; the ratio is auto / best fixed (below 1:",
        "auto spent fewer steps).",
        "",
        "| task | auto run | sweep of that parameter: mean n_tot per value | best fixed | auto: chosen per seed "
        "| auto: n_tot per seed | auto mean n_tot | auto / best |",
        "|---|---|---|---:|---|---|---:|---:|",
    ]
    for task in tasks:
        for param in ("n_rol", "n_exp"):
            sweep = next((s for s in collection.sweeps if s.task == task and s.parameter == param), None)
            points = []
            if sweep is not None:
                for value, recs in sweep.points:
                    vals = [float(r.get("value", r["n_tot"])) for r in recs]
                    points.append({"value": value, "mean": _mean(vals), "seeds": len(vals),
                                   "reached": sum(_hit(r) for r in recs), "per_seed": vals})
            best = min(points, key=lambda p: p["mean"]) if points else None
            mode = f"auto {param}"
            labels = sorted({r.get("variant", r["mode"]) for r in runs if r["env_id"] == task and r["mode"] == mode})
            for label in labels or [mode]:
                table.append(_row(task, param, points, best, label, runs))
                lines.append(_line(table[-1]))
    both = [r for r in runs if r["mode"] == "auto both"]
    if both:
        lines += ["", "## Both automatic", "", "| task | run | n_exp / n_rol per seed | n_tot per seed | mean n_tot |",
                  "|---|---|---|---|---:|"]
        for task in tasks:
            for name in sorted({r["variant"] for r in both if r["env_id"] == task}):
                rows = sorted((r for r in both if r["env_id"] == task and r["variant"] == name),
                              key=lambda r: r["seed"])
                sizes = ", ".join(f"{r['n_exp']:,} / {r['n_rol']:,}" for r in rows)
                ntots = ", ".join(_k(r["value"]) + ("" if _hit(r) else "*") for r in rows)
                lines.append(f"| {task} | {name} | {sizes} | {ntots} | {_k(_mean([r['value'] for r in rows]))} |")
    lines += _fresh(table, [r for r in everything if r["seed"] not in SWEEP_SEEDS])
    revisions = sorted({r["provenance"].get("git_revision") or "?" for r in everything})
    versions = runs[0]["provenance"].get("versions", {}) if runs else {}
    lines += ["", f"Git revision(s) of the auto runs: {', '.join(revisions)}.",
              "Versions: " + ", ".join(f"{k} {v}" for k, v in sorted(versions.items())) + "."]
    if collection.problems:
        lines += ["", "Problems reading the storage: " + "; ".join(collection.problems)]
    (out / "table.md").write_text("\n".join(lines) + "\n")
    (out / "table.json").write_text(json.dumps(table, indent=1) + "\n")
    _figures(out / "figures", table, [r for r in everything if r["seed"] not in SWEEP_SEEDS])


def _fresh(table: list[dict[str, Any]], runs: list[dict[str, Any]]) -> list[str]:
    """The sweeps' best fixed values and the default auto rules, both on seeds the sweeps never saw
    (the best of six noisy means is an optimistic estimate of that value's n_tot)."""
    out = []
    for row in table:
        best, param = row["best"], row["parameter"]
        if best is None or row["variant"] != f"auto {param}":
            continue
        fixed = [r for r in runs if r["env_id"] == row["task"] and r["mode"] == "fixed"
                 and str(r["params"].get(param)) == str(int(best["value"]))]
        auto = [r for r in runs if r["env_id"] == row["task"] and r.get("variant") == row["variant"]]
        if not fixed or not auto:
            continue
        f_mean, a_mean = _mean([r["value"] for r in fixed]), _mean([r["value"] for r in auto])
        seeds = sorted({r["seed"] for r in fixed} | {r["seed"] for r in auto})

        def per_seed(rs: list[dict[str, Any]]) -> str:
            ordered = sorted(rs, key=lambda r: r["seed"])
            return ", ".join(_k(r["value"]) + ("" if _hit(r) else "*") for r in ordered)

        chosen = ", ".join(f"{r[param]:,}" for r in sorted(auto, key=lambda r: r["seed"]))
        out.append(f"| {row['task']} | {param} | {int(best['value']):,}: {per_seed(fixed)} → {_k(f_mean)} | "
                   f"{chosen}: {per_seed(auto)} → {_k(a_mean)} | {a_mean / f_mean:.2f} | "
                   f"{', '.join(map(str, seeds))} |")
    if not out:
        return []
    return ["", "## On fresh seeds", "",
            "The sweeps' best value was picked on seeds 0, 1, 2 after seeing their n_tot, so its mean there is",
            "optimistic. Here it runs again on seeds the sweeps never saw, beside the default auto rule on the",
            "same seeds.", "",
            "| task | parameter | best fixed value: n_tot per seed → mean | auto: chosen, n_tot per seed → mean "
            "| auto / fixed | seeds |", "|---|---|---|---|---:|---|", *out]


def _row(task: str, param: str, points: list[dict[str, Any]], best: dict[str, Any] | None, label: str,
         runs: list[dict[str, Any]]) -> dict[str, Any]:
    autos = sorted((r for r in runs if r["env_id"] == task and r.get("variant", r["mode"]) == label),
                   key=lambda r: r["seed"])
    return {"task": task, "parameter": param, "variant": label, "sweep": points, "best": best,
            "auto": [{"seed": r["seed"], "chosen": r[param], "n_tot": r["value"], "reached": _hit(r),
                      "stopped": r["auto"][param]["stopped"] if r.get("auto") else None,
                      "rounds": len(r["auto"][param]["rounds"]) if r.get("auto") else None} for r in autos],
            "auto_mean": _mean([r["value"] for r in autos])}


def _line(row: dict[str, Any]) -> str:
    points, best, a_mean = row["sweep"], row["best"], row["auto_mean"]
    sweep_txt = ", ".join(f"{int(p['value']):,}: {_k(p['mean'])}" + ("" if p["reached"] == p["seeds"] else
                          f" ({p['reached']}/{p['seeds']})") for p in points) or "not run"
    best_txt = f"{int(best['value']):,} → {_k(best['mean'])}" if best else "–"
    chosen = ", ".join(f"{a['chosen']:,} ({a['stopped']})" for a in row["auto"]) or "not run"
    ntots = ", ".join(_k(a["n_tot"]) + ("" if a["reached"] else "*") for a in row["auto"]) or "–"
    ratio = f"{a_mean / best['mean']:.2f}" if best and row["auto"] and best["mean"] > 0 else "–"
    cells = (row["task"], row["variant"], sweep_txt, best_txt, chosen, ntots, _k(a_mean), ratio)
    return "| " + " | ".join(cells) + " |"


def _figures(folder: Path, table: list[dict[str, Any]], fresh: list[dict[str, Any]]) -> None:
    """Per task, n_tot over n_rol and over n_exp: the sweep (seeds 0-2), the default auto rule's
    choices on the same seeds, and both again on the fresh seeds (hollow markers)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    folder.mkdir(parents=True, exist_ok=True)
    for task in sorted({r["task"] for r in table}):
        rows = [r for r in table if r["task"] == task and r["variant"] == f"auto {r['parameter']}"]
        fig, axes = plt.subplots(1, len(rows), figsize=(5 * len(rows), 3.6), squeeze=False)
        for ax, row in zip(axes[0], rows):
            pts = row["sweep"]
            if pts:
                x = [p["value"] for p in pts]
                m = [p["mean"] / 1000 for p in pts]
                lo = [min(p["per_seed"]) / 1000 for p in pts]
                hi = [max(p["per_seed"]) / 1000 for p in pts]
                ax.plot(x, m, "o-", color="tab:blue", label="fixed (sweep), mean; range over seeds")
                ax.fill_between(x, lo, hi, color="tab:blue", alpha=0.15)
                b = row["best"]
                ax.plot([b["value"]], [b["mean"] / 1000], "*", color="tab:blue", ms=14, label="best fixed")
            for a in row["auto"]:
                ax.plot([a["chosen"]], [a["n_tot"] / 1000], "D", color="tab:red", ms=6,
                        label="auto, per seed" if a is row["auto"][0] else None)
            param = row["parameter"]
            mine = [r for r in fresh if r["env_id"] == task and r["variant"] in (f"auto {param}", )]
            best = row["best"]
            fixed = [r for r in fresh if r["env_id"] == task and r["mode"] == "fixed" and best is not None
                     and str(r["params"].get(param)) == str(int(best["value"]))]
            for i, r in enumerate(mine):
                ax.plot([r[param]], [r["value"] / 1000], "D", mfc="none", color="tab:red", ms=7,
                        label="auto, fresh seeds" if i == 0 else None)
            for i, r in enumerate(fixed):
                ax.plot([r[param]], [r["value"] / 1000], "*", mfc="none", color="tab:blue", ms=12,
                        label="best fixed, fresh seeds" if i == 0 else None)
            if (any(p["value"] == 0 for p in pts) or any(a["chosen"] == 0 for a in row["auto"])
                    or any(r[param] == 0 for r in mine)):
                ax.set_xscale("symlog", linthresh=100)
            else:
                ax.set_xscale("log")
            ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
            ax.set_xlabel(f"{row['parameter']} (steps)")
            ax.set_ylabel("n_tot (thousands)")
            ax.set_title(f"{task.split('-v')[0]}: n_tot over {row['parameter']}")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(folder / f"{task.split('-v')[0].lower()}.png", dpi=110)
        plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--out", type=Path, default=Path("benchmarks/results/auto_sizes"))
    r.add_argument("--task", action="append", required=True, metavar="TASK=BUDGET")
    r.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    r.add_argument("--mode", action="append", choices=list(MODES), help="default: the three auto modes")
    r.add_argument("--set", action="append", default=[], metavar="NAME=VALUE")
    p = sub.add_parser("report")
    p.add_argument("--out", type=Path, default=Path("benchmarks/results/auto_sizes"))
    p.add_argument("--storage", required=True)
    args = parser.parse_args(argv)
    if args.cmd == "run":
        params = dict(item.split("=", 1) for item in args.set)
        run(args.out, _tasks(args.task), args.seeds, args.mode or [m for m in MODES if m != "fixed"], params)
    else:
        report(args.out, args.storage)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
