"""An ablation is compared with ACP of its own configuration on its own seeds, not with the Table I
cell (a search's best, re-evaluated on fresh seeds): real SQLite studies on InvertedPendulum."""

from __future__ import annotations

from pathlib import Path

from acpstudy.reports.ablations import ablation_csv, ablation_markdown, ablation_table
from acpstudy.reports.collect import collect
from acpstudy.reports.reeval import plan_reevaluations
from acpstudy.reports.table import reduction
from acpstudy.study import create_study, run_worker

ACP_QUICK = {"n_rol": 200, "critic.epochs": 5, "ppo.learning_rate": 2e-4}


def test_an_ablation_is_paired_with_acp_of_its_configuration_and_seeds(tmp_path: Path, quick_spec,
                                                                       cache_dir: Path) -> None:
    url = f"sqlite:///{tmp_path / 's.db'}"

    def run(name: str, method: str, **fixed: object) -> None:
        create_study(name, quick_spec(method=method, budget=256, target=200.0, **{**ACP_QUICK, **fixed}),
                     storage_url=url, cache_dir=cache_dir)
        run_worker(name, url, n_trials=1, cache_dir=cache_dir)

    run("ip-acp", "acp")
    (reeval,) = plan_reevaluations(url, seeds=(1000,), methods=("acp",))  # the cell: seed 1000
    run_worker(reeval, url, n_trials=1, cache_dir=cache_dir)
    run("ip-acp-no-ext", "acp-no-ext")  # ACP's configuration, seed 0
    run("ip-acp-no-res", "acp-no-res", **{"ppo.learning_rate": 1e-4})  # a configuration ACP never ran

    out = collect(url)
    cell = out.results[("InvertedPendulum-v5", "acp")]
    assert cell.reevaluated and [s.seed for s in cell.per_seed] == [1000]
    assert sorted((r.source, r.trial) for r in out.acp_runs["InvertedPendulum-v5"]) == [("ip-acp", 0), (reeval, 0)]
    (row,) = ablation_table(out)
    assert row.matched_ext and row.acp_ext is not None and row.acp_ext.source == "ip-acp"
    assert [s.seed for s in row.acp_ext.per_seed] == [0]
    assert row.gain_ext == reduction(row.acp_ext, row.no_ext)
    assert not row.matched_res and row.acp_res is cell  # no ACP run at lr 1e-4: the cell, marked
    md = ablation_markdown([row])
    assert "ip-acp t0, seed 0 / ip-acp.reeval-t0, seed 1000 †" in md
    (header, line) = ablation_csv([row]).splitlines()
    assert line.endswith('"ip-acp t0, seed 0","ip-acp.reeval-t0, seed 1000 †"')
    assert header.split(",")[1:3] == ["acp_n_tot", "acp_seeds"]
