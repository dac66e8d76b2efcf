"""benchmarks/variant.py on real storages: a default pass of AP on InvertedPendulum and the same
pass again with one setting changed, each run by a real worker into its own SQLite file."""

from __future__ import annotations

import contextlib
import json
import sqlite3
from pathlib import Path

import pytest
from benchmark_scripts import load_script

from acpstudy.study import create_study, run_worker

load_script("drift")  # variant imports its neighbour drift, as a script run from benchmarks/ would
variant = load_script("variant")


def _edit(path: Path, key: str, edit) -> None:  # type: ignore[no-untyped-def]
    """Rewrite user attribute ``key`` of every trial in the file (Optuna updates no finished trial)."""
    with contextlib.closing(sqlite3.connect(path)) as db, db:
        for trial_id, value in db.execute("SELECT trial_id, value_json FROM trial_user_attributes "
                                          "WHERE key = ?", (key,)).fetchall():
            db.execute("UPDATE trial_user_attributes SET value_json = ? WHERE trial_id = ? AND key = ?",
                       (json.dumps(edit(json.loads(value))), trial_id, key))


def test_a_variant_is_put_beside_its_default_pass_seed_for_seed(tmp_path: Path, quick_spec, cache_dir: Path) -> None:
    """Its second seed ran as a study of its own (another worker): the two make one variant."""
    default, changed = tmp_path / "default.db", tmp_path / "variant.db"
    common = {"budget": 256, "eval.every": 128}
    create_study("InvertedPendulum-v5-ap", quick_spec(seeds=(0, 1), **common), storage_url=f"sqlite:///{default}",
                 cache_dir=cache_dir)
    run_worker("InvertedPendulum-v5-ap", f"sqlite:///{default}", n_trials=1, cache_dir=cache_dir)
    # the last: a variant of another suffix that ends in this one ("slow-lr"), not an "lr" of "...-ap-slow"
    for name, seed in (("InvertedPendulum-v5-ap-lr", 0), ("InvertedPendulum-v5-ap-lr.s1", 1),
                       ("InvertedPendulum-v5-ap-slow-lr", 0)):
        create_study(name, quick_spec(seeds=(seed,), **common, **{"bc.learning_rate": 3e-4}),
                     storage_url=f"sqlite:///{changed}", cache_dir=cache_dir)
        run_worker(name, f"sqlite:///{changed}", n_trials=1, cache_dir=cache_dir)

    (pair,) = variant.pairs(f"sqlite:///{default}", f"sqlite:///{changed}", "lr")
    assert [c.key for c in pair.changes] == ["bc.learning_rate"]  # the one setting, nothing else
    assert pair.same_cpu and pair.seeds == [0, 1]
    assert pair.variant.parts == "InvertedPendulum-v5-ap-lr t0 + InvertedPendulum-v5-ap-lr.s1 t0"
    # a default pass is looked up in each --default in turn: the variant's storage holds none, the next does
    (found,) = variant.pairs([f"sqlite:///{changed}", f"sqlite:///{default}"], f"sqlite:///{changed}", "lr")
    assert (found.base.study, found.base.trial, found.base.seeds) == (pair.base.study, pair.base.trial, pair.base.seeds)
    out, fig = tmp_path / "out" / "variant.md", tmp_path / "out" / "curves.png"
    variant.main(["--default", f"sqlite:///{changed}", "--default", f"sqlite:///{default}",
                  "--variant", f"sqlite:///{changed}", "--suffix", "lr", "--out", str(out), "--figure", str(fig)])
    text = out.read_text()
    assert "## InvertedPendulum-v5-ap-lr\n" in text and "`bc.learning_rate` 0.001 → 0.0003" in text
    assert "so a seed differs by the setting alone" in text
    rows = [line for line in text.splitlines() if line.startswith(("| 0 |", "| 1 |"))]
    assert len(rows) == 2 and fig.stat().st_size > 0
    curve = pair.variant.curves[0]  # "first": the first evaluation after fine-tuning began, at its step
    assert curve.steps[0] == 0 and rows[0].split(" | ")[6] == f"{curve.mean[1]:.4g} ({int(curve.steps[1])})"
    assert "Reached on " in text and "of 2 seed(s)" in text and "Resumed" not in text

    _edit(changed, "provenance", lambda p: {**p, "cpu": "another CPU (torch AVX512)"})
    _edit(changed, "per_seed", lambda seeds: [{**r, "resumed_at": [64]} if r["seed"] == 1 else r for r in seeds])
    (pair,) = variant.pairs(f"sqlite:///{default}", f"sqlite:///{changed}", "lr")
    assert not pair.same_cpu
    text = variant.report([pair], "lr")
    assert "**not the same CPU**" in text
    assert ("Resumed from a checkpoint (from there on not the uninterrupted run): seed 1 of the variant at 64 "
            "steps.") in text


def test_bad_input_is_one_line_and_writes_nothing(tmp_path: Path, quick_spec, cache_dir: Path) -> None:
    out = tmp_path / "variant.md"
    missing = f"sqlite:///{tmp_path / 'missing.db'}"
    with pytest.raises(SystemExit, match="^variant: no studies at"):
        variant.main(["--default", missing, "--variant", missing, "--suffix", "x", "--out", str(out)])
    assert not (tmp_path / "missing.db").exists()  # reading created no empty database

    url = f"sqlite:///{tmp_path / 'v.db'}"
    create_study("InvertedPendulum-v5-ap-x", quick_spec(budget=128), storage_url=url, cache_dir=cache_dir)
    with pytest.raises(SystemExit, match="no study named \\*-x with a finished seed"):  # nothing ran yet
        variant.main(["--default", url, "--variant", url, "--suffix", "x", "--out", str(out)])
    run_worker("InvertedPendulum-v5-ap-x", url, n_trials=1, cache_dir=cache_dir)
    with pytest.raises(SystemExit, match=f"'InvertedPendulum-v5-ap' has no finished default pass in {url} or {url}$"):
        variant.main(["--default", url, "--default", url, "--variant", url, "--suffix", "x", "--out", str(out)])
    create_study("InvertedPendulum-v5-ap-x.s1", quick_spec(budget=128, seeds=(1,), **{"bc.epochs": 5}),
                 storage_url=url, cache_dir=cache_dir)
    run_worker("InvertedPendulum-v5-ap-x.s1", url, n_trials=1, cache_dir=cache_dir)
    with pytest.raises(SystemExit, match="the studies of 'InvertedPendulum-v5-ap-x' ran different configurations"):
        variant.main(["--default", url, "--variant", url, "--suffix", "x", "--out", str(out)])
    assert not out.exists()


substitute = load_script("substitute")


def test_a_variant_s_cells_replace_its_task_s_in_table_one_s_means(tmp_path: Path, quick_spec, cache_dir: Path) -> None:
    """ACP and AP default passes of InvertedPendulum (a paper task), and AP again with another BC
    learning rate: the means against AP are recomputed with the variant's AP cell, ACP's stays."""
    default, changed = tmp_path / "default.db", tmp_path / "variant.db"
    common = {"budget": 256, "eval.every": 128}
    for method in ("ap", "acp"):
        name = f"InvertedPendulum-v5-{method}"
        create_study(name, quick_spec(method=method, **common), storage_url=f"sqlite:///{default}", cache_dir=cache_dir)
        run_worker(name, f"sqlite:///{default}", n_trials=1, cache_dir=cache_dir)
    create_study("InvertedPendulum-v5-ap-lr", quick_spec(**common, **{"bc.learning_rate": 3e-5}),
                 storage_url=f"sqlite:///{changed}", cache_dir=cache_dir)
    run_worker("InvertedPendulum-v5-ap-lr", f"sqlite:///{changed}", n_trials=1, cache_dir=cache_dir)

    (pair,) = variant.pairs(f"sqlite:///{default}", f"sqlite:///{changed}", "lr")
    cell = substitute.variant_result(pair)
    assert (cell.task, cell.method, cell.budget) == ("InvertedPendulum-v5", "ap", 256)
    assert cell.per_seed == (pair.variant.seeds[0],)
    collection = substitute.collect(f"sqlite:///{default}")
    after = substitute.substituted(collection, [cell])
    assert after.results[("InvertedPendulum-v5", "ap")] is cell
    assert after.results[("InvertedPendulum-v5", "acp")] is collection.results[("InvertedPendulum-v5", "acp")]
    assert collection.results[("InvertedPendulum-v5", "ap")] is not cell  # the collection itself is kept

    out = tmp_path / "sub.md"
    substitute.main(["--default", f"sqlite:///{default}", "--variant", f"sqlite:///{changed}", "--suffix", "lr",
                     "--task", "InvertedPendulum-v5", "--out", str(out)])
    text = out.read_text()
    acp = collection.results[("InvertedPendulum-v5", "acp")].penalised_mean()
    old, new = collection.results[("InvertedPendulum-v5", "ap")].penalised_mean(), cell.penalised_mean()
    assert acp is not None and old is not None and new is not None
    (ap_row,) = [line for line in text.splitlines() if line.startswith("| AP |")]
    assert ap_row.split(" | ")[3:5] == [f"{100 * (1 - acp / old):.1f}% (1)", f"{100 * (1 - acp / new):.1f}% (1)"]
    assert "| ap | `InvertedPendulum-v5-ap`: " in text and "| `InvertedPendulum-v5-ap-lr t0`: " in text
    with pytest.raises(SystemExit, match="^substitute: no Hopper-v5 study named \\*-lr with a finished seed"):
        substitute.main(["--default", f"sqlite:///{default}", "--variant", f"sqlite:///{changed}", "--suffix", "lr",
                         "--task", "Hopper-v5", "--out", str(tmp_path / "none.md")])
    assert not (tmp_path / "none.md").exists()


def test_substitute_names_what_it_cannot_replace(tmp_path: Path) -> None:
    out = tmp_path / "sub.md"
    empty = f"sqlite:///{tmp_path / 'empty.db'}"
    with pytest.raises(SystemExit, match="^variant: no studies at"):
        substitute.main(["--default", empty, "--variant", empty, "--suffix", "x", "--task", "Hopper-v5",
                         "--out", str(out)])
    with pytest.raises(SystemExit, match="^substitute: CartPole-v1 is not one of the paper's 15 tasks$"):
        substitute.main(["--default", empty, "--variant", empty, "--suffix", "x", "--task", "CartPole-v1",
                         "--out", str(out)])
    assert not out.exists() and not (tmp_path / "empty.db").exists()
