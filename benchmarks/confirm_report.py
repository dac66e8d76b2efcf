"""Confirmed crossings against single ones: n_fine per seed, the crossings a confirmation turned
down, and what the confirmations cost in evaluation steps.

Reads pairs of ``acpstudy run --json`` results named ``<label>-confirm<K>-seed<S>.json`` (K = 0:
off, else ``--eval-confirm K``) from ``--dir`` and writes a Markdown table (``--out``):

    .venv/bin/python benchmarks/confirm_report.py --dir benchmarks/results/confirm \\
        --out benchmarks/results/confirm/report.md
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

NAME = re.compile(r"(?P<label>.+)-confirm(?P<k>\d+)-seed(?P<seed>\d+)\.json$")


def _summary(d: dict) -> dict:
    c = d["curve"]
    pooled = c.get("pooled") or [None] * len(c["steps"])
    turned_down = [(s, m, p) for s, m, p in zip(c["steps"], c["mean"], pooled) if p is not None and p < d["target"]]
    return {"n_fine": d["n_fine"], "reached": d["reached"], "eval_steps": d["eval_steps"],
            "turned_down": turned_down, "final": d["final_return"], "revision": d["provenance"]["git_revision"]}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--dir", type=Path, required=True)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    runs: dict[tuple[str, int], dict[int, dict]] = {}
    targets: dict[str, float] = {}
    for f in sorted(args.dir.glob("*.json")):
        m = NAME.match(f.name)
        if m is None:
            continue
        d = json.loads(f.read_text())
        targets[m["label"]] = d["target"]
        runs.setdefault((m["label"], int(m["seed"])), {})[int(m["k"])] = _summary(d)
    lines = ["| run | seed | G_tar | n_fine single | n_fine confirmed | crossings turned down (training step, n_fro "
             "included: first evaluation's mean / pooled mean) | eval steps single | eval steps confirmed |",
             "|---|---:|---:|---:|---:|---|---:|---:|"]
    for (label, seed), by_k in sorted(runs.items()):
        if 0 not in by_k or len(by_k) < 2:
            continue
        single = by_k[0]
        for k, conf in sorted(by_k.items()):
            if k == 0:
                continue

            def fmt(r: dict) -> str:
                return f"{r['n_fine']:,}" + ("" if r["reached"] else " (missed)")

            down = "; ".join(f"{s:,}: {m:.4g} / {q:.4g}" for s, m, q in conf["turned_down"]) or "none"
            lines.append(f"| {label} (K={k}) | {seed} | {targets[label]:.4g} | {fmt(single)} | {fmt(conf)} | {down} | "
                         f"{single['eval_steps']:,} | {conf['eval_steps']:,} |")
    revisions = sorted({r["revision"] for by_k in runs.values() for r in by_k.values()})
    text = ("# Confirmed crossings (`--eval-confirm K`) against single ones\n\n" + "\n".join(lines) +
            f"\n\nRevisions: {', '.join(revisions)}. Command: see the docstring of `benchmarks/confirm_report.py`.\n")
    args.out.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
