"""Export from trials recorded as the objective records them, without running any: a real SQLite
storage, the real collect -> Table I -> files path, in seconds (the slow tests in test_export.py run
real studies for it)."""

from __future__ import annotations

from pathlib import Path

import optuna
import pytest

from acpstudy.cli import main
from acpstudy.objectives import VALUE_RULE, search_space
from acpstudy.records import SeedCurve, SeedResult, TrialRecord
from acpstudy.study import StudySpec, create_study
from acpstudy.tasks import get_task

#: (method, n_exp, n_rol, n_fro, n_fine of seed 0): each further seed takes 100 more fine-tuning steps
RUNS = (("np", 0, 0, 0, 5000), ("ap", 100, 0, 0, 3000), ("pirl", 100, 0, 900, 3000), ("acp", 100, 1000, 0, 400))


def _record(n_exp: int, n_rol: int, n_fro: int, n_fine: int) -> TrialRecord:
    seeds = []
    for s in range(3):
        fine = n_fine + 100 * s
        total = n_exp + n_rol + n_fro + fine
        seeds.append(SeedResult(seed=1000 + s, n_exp=n_exp, n_rol=n_rol, n_fro=n_fro, n_fine=fine, n_tot=total,
                                reached=True, value=total, final_return=1000.0))
    curves = tuple(SeedCurve(1000 + s, (0, 512, 1024), (100.0, 600.0, 1000.0), (5.0, 50.0, 0.0)) for s in range(3))
    return TrialRecord(tuple(seeds), curves, wall_seconds=3.0, value_rule=VALUE_RULE)


def _storage(tmp_path: Path) -> str:
    """InvertedPendulum's four methods, one recorded trial each, in a real SQLite file."""
    url = f"sqlite:///{tmp_path / 's.db'}"
    task = get_task("InvertedPendulum-v5")
    for method, *steps in RUNS:
        spec = StudySpec(task=task.env_id, method=method, space=search_space(method, task, groups=()),
                         seeds=(1000, 1001, 1002), budget=10_000, sampler="random")
        study, created = create_study(f"ip-{method}", spec, storage_url=url, build_expert=False)
        assert created
        record = _record(*steps)
        study.add_trial(optuna.create_trial(value=record.mean("n_tot"),
                                            user_attrs={"params": {}, "seeds": [1000, 1001, 1002],
                                                        **record.user_attrs()}))
    return url


@pytest.mark.slow  # about 10 s here: the figures are drawn
@pytest.mark.integration
def test_table_one_from_recorded_trials(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    url = _storage(tmp_path)
    out = tmp_path / "report"
    assert main(["export", "--storage", url, "--out", str(out), "--no-reeval", "--no-dashboard"]) == 0
    capsys.readouterr()
    md = (out / "table1.md").read_text()
    row = next(line for line in md.splitlines() if line.startswith("| InvertedPendulum |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    # NP n_PPO, n_exp, AP n_fine, AP n_tot, PIRL n_fro, n_fine, n_tot, ACP n_rol, n_fine, n_tot (thousands)
    assert [c.split(" [")[0] for c in cells[1:11]] == ["5.1", "0.1", "3.1", "3.2", "0.9", "3.1", "4.1", "1.0", "0.5",
                                                     "**1.6"]
    # ACP's reduction: 1 - 1600/5100 against NP, with a stratified-bootstrap interval over the seeds
    assert cells[11].startswith("68.6% [") and cells[12].startswith("50.0% [") and cells[13].startswith("61.0% [")
    csv = (out / "table1.csv").read_text()
    assert csv.splitlines()[0].startswith("env,np_n_tot,") and "InvertedPendulum" in csv
    assert (out / "figures" / "curves-invertedpendulum.png").is_file()


@pytest.mark.slow  # about 20 s here: two exports draw their figures
@pytest.mark.integration
def test_paper_tasks_with_a_task_keeps_only_that_task_s_row(tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    """``--paper-tasks`` gives the paper's 15 rows in its order, studies or not; with ``--task`` only
    the paper's tasks among those asked for (it gave all 15 rows, 14 of them empty)."""
    url = _storage(tmp_path)
    envs = {}
    for name, extra in (("all", []), ("one", ["--task", "InvertedPendulum-v5"])):
        out = tmp_path / name
        assert main(["export", "--storage", url, "--out", str(out), "--no-reeval", "--no-dashboard",
                     "--format", "csv", "--paper-tasks", *extra]) == 0
        rows = [line.split(",")[0] for line in (out / "table1.csv").read_text().splitlines()[1:]]
        envs[name] = [r for r in rows if not r.startswith("average_")]
    capsys.readouterr()
    assert len(envs["all"]) == 15 and envs["all"][0] == "Walker2d" and "InvertedPendulum" in envs["all"]
    assert envs["one"] == ["InvertedPendulum"]
