"""``acpstudy export`` from a storage of small real studies: every number recomputed, bad input."""

from __future__ import annotations

import csv
import json
import re
import sqlite3
from pathlib import Path

import optuna
import pytest
from optuna.trial import TrialState

from acpstudy.cli import main
from acpstudy.reports.collect import reeval_name
from acpstudy.storage import open_storage

REEVAL = (1000, 1001)  # the seeds of the conftest re-evaluations

METHODS = ("np", "ap", "pirl", "acp")


def _best(study: optuna.Study) -> optuna.trial.FrozenTrial:
    done = [t for t in study.trials if t.state == TrialState.COMPLETE]
    return min(done, key=lambda t: (t.value, t.number))


def _reeval_seeds(url: str, method: str) -> list[dict]:
    """The per-seed records export must use: the stored re-evaluation of the best search trial."""
    best = _best(optuna.load_study(study_name=f"ip-{method}", storage=url))
    reeval = optuna.load_study(study_name=reeval_name(f"ip-{method}", best.number), storage=url)
    (trial,) = [t for t in reeval.trials if t.state == TrialState.COMPLETE]
    # the re-evaluation is the best trial's configuration on fresh seeds
    assert trial.user_attrs["seeds"] == list(REEVAL)
    assert {k: v for k, v in trial.user_attrs["params"].items()} == {
        k: v for k, v in best.user_attrs["params"].items() if k != "tau_fraction"}
    return trial.user_attrs["per_seed"]


def _mean(records: list[dict], key: str) -> float:
    return sum(r[key] for r in records) / len(records)


def _export(capsys: pytest.CaptureFixture[str], url: str, out: Path, *extra: str) -> tuple[int, str, str]:
    rc = main(["export", "--storage", url, "--out", str(out), "--no-reeval", *extra])
    captured = capsys.readouterr()
    return rc, captured.out, captured.err


@pytest.mark.slow  # the four real studies of conftest.py (about 2 minutes here)
def test_table_one_in_three_formats_recomputed_from_the_trials(storage_copy: str, tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "report"
    rc, stdout, err = _export(capsys, storage_copy, out)
    assert rc == 0, err
    assert "Traceback" not in err
    assert {p.name for p in out.iterdir()} >= {"table1.tex", "table1.md", "table1.csv", "report.json", "figures"}
    seeds = {m: _reeval_seeds(storage_copy, m) for m in METHODS}
    (row,) = [r for r in csv.DictReader((out / "table1.csv").open()) if r["env"] == "InvertedPendulum"]

    def close(cell: str, value: float) -> bool:
        return cell != "" and float(cell) == pytest.approx(value, rel=1e-5, abs=1e-6)

    reached = {m: all(s["reached"] for s in seeds[m]) for m in METHODS}
    for m in METHODS:
        assert row[f"{m}_seeds"] == "2" and row[f"{m}_reevaluated"] == "true"
        assert row[f"{m}_reached"] == str(reached[m]).lower()
        assert (row[f"{m}_n_tot"] == "") if not reached[m] else close(row[f"{m}_n_tot"], _mean(seeds[m], "n_tot"))
    assert close(row["n_exp"], _mean(seeds["acp"], "n_exp"))
    assert close(row["ap_n_fine"], _mean(seeds["ap"], "n_fine"))
    assert close(row["pirl_n_fro"], _mean(seeds["pirl"], "n_fro"))
    assert close(row["pirl_n_fine"], _mean(seeds["pirl"], "n_fine"))
    assert close(row["acp_n_rol"], _mean(seeds["acp"], "n_rol"))
    assert close(row["acp_n_fine"], _mean(seeds["acp"], "n_fine"))
    for s in seeds["acp"]:  # the step accounting holds in what the table is made of
        assert s["n_tot"] == s["n_exp"] + s["n_rol"] + s["n_fro"] + s["n_fine"]
    for x in ("np", "ap", "pirl"):
        if not reached["acp"]:
            assert row[f"reduction_vs_{x}"] == ""
        elif not reached[x]:
            assert close(row[f"reduction_vs_{x}"], 100.0)  # the paper's rule for a method that did not converge
        else:
            expect = 100 * (1 - _mean(seeds["acp"], "n_tot") / _mean(seeds[x], "n_tot"))
            assert close(row[f"reduction_vs_{x}"], expect)
            lo, hi = float(row[f"reduction_vs_{x}_ci_low"]), float(row[f"reduction_vs_{x}_ci_high"])
            assert lo <= hi
    averages = {r["env"]: r for r in csv.DictReader((out / "table1.csv").open()) if r["env"].startswith("average")}
    assert averages["average_mean_vs_ap"]["reduction_vs_ap"] == row["reduction_vs_ap"]  # one task: mean = its value

    # Markdown: the lowest n_tot of the row in bold, seed counts stated, CIs in brackets
    md = (out / "table1.md").read_text()
    assert md == stdout.split("wrote ")[0]
    tots = {m: _mean(seeds[m], "n_tot") for m in METHODS if reached[m]}
    best = min(tots, key=tots.get)
    assert f"**{tots[best] / 1000:.1f}" in md and md.count("**") == 2
    assert "mean over 2 seeds" in md and "95% bootstrap CI" in md

    # LaTeX: a tabular body with the paper's 18 columns in every row, braces balanced
    tex = (out / "table1.tex").read_text()
    assert tex.startswith("\\begin{tabular}{") and tex.rstrip().endswith("\\end{tabular}")
    assert tex.count("{") == tex.count("}")
    spec = re.match(r"\\begin\{tabular\}\{(.*)\}\n", tex).group(1)
    n_cols = len(re.findall(r"p\{1pt\}|\bc\b", spec))
    assert n_cols == 18
    body = [ln for ln in tex.splitlines() if ln.startswith("\\texttt{")]
    assert len(body) == 1 and body[0].count("&") == n_cols - 1 and body[0].endswith("\\\\")
    assert f"\\textbf{{{tots[best] / 1000:.1f}}}" in body[0]

    # where every number came from
    report = json.loads((out / "report.json").read_text())
    assert report["created"]["git_revision"] and {s["method"] for s in report["sources"]} == set(METHODS)
    assert all(s["seeds"] == list(REEVAL) for s in report["sources"])


@pytest.mark.slow  # the four real studies of conftest.py (about 2 minutes here)
def test_figures_and_note_go_into_the_studies(storage_copy: str, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    rc, _, err = _export(capsys, storage_copy, tmp_path / "r")
    assert rc == 0, err
    (row,) = [r for r in csv.DictReader((tmp_path / "r" / "table1.csv").open()) if r["env"] == "InvertedPendulum"]
    has_reductions = any(row[f"reduction_vs_{x}"] for x in ("np", "ap", "pirl"))  # ACP reached G_tar
    expected = ["curves-invertedpendulum", *(["reductions"] if has_reductions else [])]
    for name in expected:
        for ext in ("png", "pdf"):
            assert (tmp_path / "r" / "figures" / f"{name}.{ext}").stat().st_size > 1000
    assert (tmp_path / "r" / "figures" / "reductions.png").exists() == has_reductions
    from optuna_dashboard._custom_plot_data import get_plotly_graph_objects

    study = optuna.load_study(study_name="ip-acp", storage=storage_copy)
    graphs = get_plotly_graph_objects(study._storage.get_study_system_attrs(study._study_id))
    assert set(expected) <= set(graphs)
    figure = json.loads(graphs["curves-invertedpendulum"])
    assert {t["name"] for t in figure["data"] if t.get("showlegend") is not False} >= {"ACP (2 seeds)", "NP (2 seeds)"}
    from optuna_dashboard import get_note

    assert "Table I" in get_note(study)


def test_a_storage_without_studies(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    url = f"sqlite:///{tmp_path / 'empty.db'}"
    open_storage(url, heartbeat=False)  # a real, empty Optuna database
    rc, _, err = _export(capsys, url, tmp_path / "r")
    assert rc == 2 and err.strip().count("\n") == 0 and "no studies in" in err and "Traceback" not in err
    assert not (tmp_path / "r").exists()
    rc, _, err = _export(capsys, f"sqlite:///{tmp_path / 'missing.db'}", tmp_path / "r")
    assert rc == 2 and "does not exist" in err and not (tmp_path / "missing.db").exists()


@pytest.mark.slow  # the four real studies of conftest.py (about 2 minutes here)
def test_a_study_lacking_a_method_gives_a_partial_table(storage_copy: str, tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    optuna.delete_study(study_name="ip-pirl", storage=storage_copy)
    rc, stdout, err = _export(capsys, storage_copy, tmp_path / "r")
    assert rc == 0 and "Traceback" not in err
    assert "no study of method pirl" in err
    (row,) = [r for r in csv.DictReader((tmp_path / "r" / "table1.csv").open()) if r["env"] == "InvertedPendulum"]
    assert row["missing"] == "pirl" and row["pirl_n_tot"] == "" and row["reduction_vs_pirl"] == ""
    assert row["np_n_tot"] != "" or row["np_reached"] == "false"
    md = (tmp_path / "r" / "table1.md").read_text()
    assert "| n/a | n/a | n/a |" in md and "Missing or left out" in md


def _corrupt(url: str, trial_id: int, key: str, value: object) -> None:
    """Overwrite a finished trial's user attribute in the SQLite file itself (Optuna refuses to)."""
    with sqlite3.connect(url[len("sqlite:///"):]) as db:
        n = db.execute("UPDATE trial_user_attributes SET value_json = ? WHERE trial_id = ? AND key = ?",
                       (json.dumps(value), trial_id, key)).rowcount
    assert n == 1


@pytest.mark.slow  # the four real studies of conftest.py (about 2 minutes here)
def test_corrupted_attributes_are_reported_not_raised(storage_copy: str, tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    storage = open_storage(storage_copy, heartbeat=False, create=False)
    best = _best(optuna.load_study(study_name="ip-ap", storage=storage_copy))
    reeval = optuna.load_study(study_name=reeval_name("ip-ap", best.number), storage=storage_copy)
    (trial,) = reeval.trials
    _corrupt(storage_copy, trial._trial_id, "curves", [{"seed": 1000, "steps": "garbage"}])
    acp = optuna.load_study(study_name="ip-acp", storage=storage_copy)
    # a figure attribute of optuna-dashboard, corrupted: half a JSON document
    storage.set_study_system_attr(acp._study_id, "dashboard:plot_data:curves-invertedpendulum:0", '{"data": [')
    rc, _, err = _export(capsys, storage_copy, tmp_path / "r")
    assert rc == 0 and "Traceback" not in err
    assert re.search(r"ip-ap\.reeval-t\d+: trial 0 has a corrupted curves attribute", err)
    from optuna_dashboard._custom_plot_data import get_plotly_graph_objects

    graphs = get_plotly_graph_objects(storage.get_study_system_attrs(acp._study_id))
    names = {t.get("name") for t in json.loads(graphs["curves-invertedpendulum"])["data"]}
    assert "ACP (2 seeds)" in names and not any(str(n).startswith("AP ") for n in names)  # AP's curves left out
    (row,) = [r for r in csv.DictReader((tmp_path / "r" / "table1.csv").open()) if r["env"] == "InvertedPendulum"]
    assert row["ap_seeds"] == "2"  # the numbers of the table did not depend on the curves
    # per_seed corrupted: that method is left out and marked, the rest stays
    _corrupt(storage_copy, trial._trial_id, "per_seed", "not a list")
    rc, _, err = _export(capsys, storage_copy, tmp_path / "r2")
    assert rc == 0 and "no readable per_seed attribute" in err
    (row,) = [r for r in csv.DictReader((tmp_path / "r2" / "table1.csv").open()) if r["env"] == "InvertedPendulum"]
    assert row["missing"] == "ap" and row["ap_n_tot"] == ""


@pytest.mark.slow  # the four real studies of conftest.py (about 2 minutes here)
def test_unknown_format(storage_copy: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc, _, err = _export(capsys, storage_copy, tmp_path / "r", "--format", "html")
    assert rc == 2 and "unknown export format 'html'" in err and not (tmp_path / "r").exists()


@pytest.mark.slow  # the four real studies of conftest.py (about 2 minutes here)
def test_export_of_one_task(storage_copy: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``--task`` re-evaluates and reports only that task: another task's study (here one without
    a finished trial, which an unfiltered export warns about) is left alone."""
    from acpstudy.objectives import search_space
    from acpstudy.study import StudySpec, create_study
    from acpstudy.tasks import get_task

    idp = get_task("InvertedDoublePendulum-v5")
    spec = StudySpec(task=idp.env_id, method="np", space=search_space("np", idp), budget=8192)
    create_study("idp-np", spec, storage_url=storage_copy, build_expert=False)
    rc, everything, err = _export(capsys, storage_copy, tmp_path / "all")
    assert rc == 0 and "study idp-np (InvertedDoublePendulum-v5, np): no COMPLETE trial yet" in err
    rc, one, err = _export(capsys, storage_copy, tmp_path / "ip", "--task", "InvertedPendulum-v5")
    assert rc == 0 and "idp-np" not in err
    assert "InvertedDoublePendulum" in everything and "InvertedDoublePendulum" not in one
    rows = [list(csv.DictReader((tmp_path / d / "table1.csv").open())) for d in ("all", "ip")]
    ip = [[r for r in t if r["env"] == "InvertedPendulum"] for t in rows]
    assert len(ip[0]) == 1 and ip[0] == ip[1] and not [r for r in rows[1] if r["env"] == "InvertedDoublePendulum"]
    rc, _, err = _export(capsys, storage_copy, tmp_path / "hop", "--task", "Hopper-v5")
    assert rc == 2 and err.count("\n") == 1 and "no studies of Hopper-v5" in err
    assert "its tasks: InvertedDoublePendulum-v5, InvertedPendulum-v5" in err and not (tmp_path / "hop").exists()


@pytest.mark.slow  # the four real studies of conftest.py (about 2 minutes here)
def test_reevaluation_of_one_method(storage_copy: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``--reeval-method acp`` re-runs only ACP's best trial; AP, whose re-evaluation is gone,
    is reported from its search trial, not re-run."""
    for name in optuna.get_all_study_names(storage_copy):
        if name.startswith(("ip-acp.reeval", "ip-ap.reeval")):
            optuna.delete_study(study_name=name, storage=storage_copy)
    rc = main(["export", "--storage", storage_copy, "--out", str(tmp_path / "r"), "--no-dashboard",
               "--reeval-seeds", str(len(REEVAL)), "--reeval-method", "acp"])
    err = capsys.readouterr().err
    assert rc == 0, err
    names = optuna.get_all_study_names(storage_copy)
    assert [n for n in names if n.startswith("ip-acp.reeval")]
    assert not [n for n in names if n.startswith("ip-ap.reeval")]
    assert _reeval_seeds(storage_copy, "acp")  # finished, on the fresh seeds, with the best trial's parameters
    (row,) = [r for r in csv.DictReader((tmp_path / "r" / "table1.csv").open()) if r["env"] == "InvertedPendulum"]
    assert row["acp_reevaluated"] == "true" and row["ap_reevaluated"] == "false" and row["np_reevaluated"] == "true"
    rc = main(["export", "--storage", storage_copy, "--out", str(tmp_path / "bad"), "--reeval-method", "sac"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "invalid choice: 'sac'" in err and not (tmp_path / "bad").exists()
