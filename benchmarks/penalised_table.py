"""Table I's n_tot with every seed counted: a seed that missed G_tar counts its whole budget.

`acpstudy export` leaves a method's n_tot undefined ("−") unless all its seeds reached G_tar,
as the paper does. With few seeds and capped budgets that leaves most reductions undefined; this
reads the same records (the re-evaluations where stored, else the search trials) and reports the
studies' own objective, the penalised mean n_tot (`n_exp + n_rol + budget` for a seed that
missed), and the reductions it gives. Where the method compared against missed on some seed, its
penalised mean is a lower bound of its true cost, so the reduction of ACP against it is one too
(and the other way round).

    .venv/bin/python benchmarks/penalised_table.py --storage sqlite:///runs/reproduction.db \\
        --out benchmarks/results/reproduction-5tasks
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from acpstudy.provenance import collect_provenance
from acpstudy.reports.collect import collect
from acpstudy.tasks import paper_table

METHODS = ("np", "ap", "pirl", "acp", "acp-no-ext", "acp-no-res")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--storage", required=True)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    c = collect(args.storage)
    rows = []
    for task in c.tasks:
        row: dict = {"task": task}
        for m in METHODS:
            r = c.results.get((task, m))
            if r is None:
                continue
            reached = r.n_reached
            row[m] = {"penalised_mean": r.penalised_mean(), "reached": reached, "seeds": r.seeds,
                      "reevaluated": r.reevaluated, "values": r.penalised()}
        acp = row.get("acp")
        for other in ("np", "ap", "pirl"):
            if acp and other in row:
                row[f"reduction_vs_{other}"] = 100.0 * (1.0 - acp["penalised_mean"] / row[other]["penalised_mean"])
        rows.append(row)
    means = {}
    for other in ("np", "ap", "pirl"):
        v = [r[f"reduction_vs_{other}"] for r in rows if f"reduction_vs_{other}" in r]
        means[other] = {"tasks": len(v), "mean": sum(v) / len(v) if v else None}
    lines = ["Penalised mean n_tot in thousands (a seed that missed G_tar counts its budget; reached/seeds in "
             "brackets; * = numbers from the search trial, not re-evaluated).", "",
             "| task | " + " | ".join(METHODS) + " | ACP vs NP | vs AP | vs PIRL |",
             "|---|" + "---:|" * (len(METHODS) + 3)]
    for r in rows:
        cells = []
        for m in METHODS:
            x = r.get(m)
            cells.append("" if x is None else f"{x['penalised_mean'] / 1000:.1f} ({x['reached']}/{x['seeds']})"
                         + ("" if x["reevaluated"] else "*"))
        red = [f"{r[k]:.1f}%" if k in r else "" for k in ("reduction_vs_np", "reduction_vs_ap", "reduction_vs_pirl")]
        lines.append(f"| {r['task']} | " + " | ".join(cells + red) + " |")
    paper = paper_table()
    lines += ["", "Next to the paper's Table I (steps in thousands; ours: the strict mean where every seed reached,",
              "else the penalised mean with reached/seeds; paper: − = NP did not reach G_tar within 1e6):", "",
              "| task | NP ours | NP paper | AP ours | AP paper | PIRL ours | PIRL paper | ACP ours | ACP paper |",
              "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        ref = paper.get(r["task"].split("-v")[0], {})
        cells = []
        for m, key in (("np", "np_ppo"), ("ap", "ap_tot"), ("pirl", "pirl_tot"), ("acp", "acp_tot")):
            x = r.get(m)
            ours = "" if x is None else (f"{x['penalised_mean'] / 1000:.1f}" if x["reached"] == x["seeds"]
                                          else f"≥{x['penalised_mean'] / 1000:.1f} ({x['reached']}/{x['seeds']})")
            theirs = ref.get(key)
            cells += [ours, "−" if theirs is None else f"{theirs / 1000:.1f}"]
        lines.append(f"| {r['task']} | " + " | ".join(cells) + " |")
    lines += ["", "Mean reduction of ACP over the tasks: " + ", ".join(
        f"vs {k.upper()} {v['mean']:.1f}% ({v['tasks']} tasks)" for k, v in means.items() if v["mean"] is not None)
        + " (the paper, over 15 tasks: 86.1% vs NP, 30.9% vs AP, 20.5% vs PIRL)."]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "penalised.md").write_text("\n".join(lines) + "\n")
    (args.out / "penalised.json").write_text(json.dumps(
        {"rows": rows, "means": means, "storage": c.storage, "provenance": collect_provenance().to_dict()},
        indent=2) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
