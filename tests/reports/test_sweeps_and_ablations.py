"""The rollout and expert-steps sweeps (one command each) and the ablation table, exported."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import optuna
import pytest
from conftest import make_studies  # tests/reports/conftest.py
from optuna.trial import TrialState

from acpstudy.cli import main

QUICK = ["--seeds", "1", "--fix", "bc.epochs=20", "--fix", "critic.epochs=20", "--fix", "eval.every=256",
         "--fix", "eval.episodes=5"]


@pytest.mark.slow  # real sweep studies
def test_rollout_and_expert_sweeps(tmp_path: Path, cache_dir: Path, ip_expert,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    url = f"sqlite:///{tmp_path / 'sweeps.db'}"
    base = ["study", "sweep", "--task", "InvertedPendulum-v5", "--storage", url, "--cache-dir", str(cache_dir)]
    assert main([*base, "--over", "n_rol", "--values", "0,400", "--budget", "2048", "--fix", "n_exp=300",
                 *QUICK]) == 0
    assert main([*base, "--over", "n_exp", "--values", "30,1000", *QUICK]) == 0
    capsys.readouterr()
    rol = optuna.load_study(study_name="InvertedPendulum-v5-sweep-n_rol", storage=url)
    done = [t for t in rol.trials if t.state == TrialState.COMPLETE]
    assert sorted(t.params["n_rol"] for t in done) == [0, 400]  # the whole grid, no more
    spent = {t.params["n_rol"]: t.user_attrs["per_seed"][0]["n_rol"] for t in done}
    assert spent[0] == 0 and spent[400] >= 400  # n_rol = 0: no critic pretraining; else whole episodes
    assert main(["export", "--storage", url, "--out", str(tmp_path / "r"), "--no-reeval"]) == 0
    err = capsys.readouterr().err
    assert "Traceback" not in err
    sweeps = {s["parameter"]: s for s in json.loads((tmp_path / "r" / "sweeps.json").read_text())}
    assert [p["value"] for p in sweeps["n_rol"]["points"]] == [0, 400]
    assert [p["value"] for p in sweeps["n_exp"]["points"]] == [30, 1000]
    returns = [p["per_seed"][0]["initial_return"] for p in sweeps["n_exp"]["points"]]
    assert returns[1] > returns[0]  # BC on 1000 expert steps beats BC on 30
    tables = (tmp_path / "r" / "sweeps.md").read_text()  # the same records as tables, per grid value
    assert "InvertedPendulum-v5, AP over n_exp" in tables and "InvertedPendulum-v5, ACP over n_rol" in tables
    assert f"| 1,000 | 1 | {returns[1]:,.4g} |" in tables
    for name in ("sweep-invertedpendulum-n-rol", "sweep-invertedpendulum-n-exp"):
        assert (tmp_path / "r" / "figures" / f"{name}.png").stat().st_size > 1000


@pytest.mark.slow  # the four real studies of conftest.py
def test_ablation_table(storage_copy: str, tmp_path: Path, cache_dir: Path,
                        capsys: pytest.CaptureFixture[str]) -> None:
    make_studies(storage_copy, cache_dir, ("acp-no-ext",))
    assert main(["export", "--storage", storage_copy, "--out", str(tmp_path / "r"), "--no-reeval"]) == 0
    capsys.readouterr()
    (row,) = csv.DictReader((tmp_path / "r" / "ablations.csv").open())
    acp, no_ext = (optuna.load_study(study_name=n, storage=storage_copy).trials[0] for n in ("ip-acp", "ip-acp-no-ext"))
    # ACP of the ablation's configuration on its seeds (0, 1) where the grid gave both the same
    # learning rate, else the cell (ACP's best re-evaluated on 1000, 1001), marked
    paired = "ip-acp t0, seeds 0-1" if acp.params == no_ext.params else "ip-acp.reeval-t0, seeds 1000-1001 †"
    assert row["acp_ext_run"] == paired and row["no_ext_seeds"] == "2"
    if row["acp_n_tot"] and row["no_ext_n_tot"]:
        expect = 100 * (1 - float(row["acp_n_tot"]) / float(row["no_ext_n_tot"]))
        assert float(row["gain_ext_percent"]) == pytest.approx(expect, rel=1e-4)
    assert "no ext. step limit" in (tmp_path / "r" / "ablations.md").read_text()
    assert (tmp_path / "r" / "figures" / "ablations.png").is_file()


def test_a_sweep_band_is_the_seed_range_and_never_below_zero() -> None:
    """Three skewed n_tot runs (0.1k, 40k, 281k, as in the reproduction's n_rol = 0 point) give a
    mean - std far below zero; the band shows the seeds' range instead."""
    from acpstudy.reports.collect import SweepResult
    from acpstudy.reports.figures import sweep_figure

    recs = tuple({"n_tot": n, "value": n, "reached": True} for n in (100, 40_100, 281_124))
    sweep = SweepResult(task="InvertedPendulum-v5", method="acp", study="s", parameter="n_rol",
                        points=((0.0, recs), (1000.0, recs[:2])), target=950.0)
    (series,) = sweep_figure(sweep).series
    assert series.low == (0.1, 0.1) and series.high == (281.124, 40.1)
    assert series.y[0] == pytest.approx((0.1 + 40.1 + 281.124) / 3)


def test_an_expert_sweep_says_how_far_bc_is_from_doing_nothing(tmp_path: Path,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    """Ant's G_tar (1,327) lies a quarter above standing still (995): BC's 305 at 1,000 steps is
    0.23 of G_tar but -2.08 of the way, worse than doing nothing; the table says both, with the
    R_trivial of the bank's window, and nothing where the window is for another G_tar."""
    from acpstudy.reports.collect import Collection, SweepResult
    from acpstudy.reports.export import sweeps_markdown

    (tmp_path / "Ant-v5").mkdir()
    window = {"target": 1327.158, "baseline": 994.92, "fraction": 0.65}
    (tmp_path / "Ant-v5" / "meta.json").write_text(json.dumps({"window": window}))
    monkeypatch.setenv("ACPSTUDY_EXPERT_BANK", str(tmp_path))
    recs = tuple({"initial_return": r} for r in (321.1, 63.3, 531.4))
    collection = Collection(storage="sqlite:///memory")
    collection.sweeps.append(SweepResult(task="Ant-v5", method="ap", study="s", parameter="n_exp",
                                         points=((1000.0, recs),), target=1327.158))
    text = sweeps_markdown(collection)
    assert "(G_tar 1327, R_trivial 994.9; BC return at step 0)" in text
    from acpstudy.reports.figures import sweep_figure  # the figure draws doing nothing, and the expert above it

    lines = dict((label, y) for y, label in sweep_figure(collection.sweeps[0]).hlines)
    assert lines["R_trivial (doing nothing)"] == pytest.approx(994.92 / 1327.158)
    assert lines["G_exp (0.65 of the way from R_trivial)"] == pytest.approx((994.92 + 0.65 * 332.238) / 1327.158)
    assert "| 1,000 | 3 | 305.3 | 63.3 to 531.4 | 0.23 | -2.08 |" in text
    collection.sweeps[0] = SweepResult(task="Ant-v5", method="ap", study="s", parameter="n_exp",
                                       points=((1000.0, recs),), target=2000.0)  # another G_tar: no baseline
    assert "| 1,000 | 3 | 305.3 | 63.3 to 531.4 | 0.15 |  |" in sweeps_markdown(collection)


def test_a_sweep_point_run_under_another_configuration_is_named_not_mixed_in() -> None:
    """A sweep's trials that ran after a task default changed (Pusher's obs_min_std, 0 -> 0.1, between
    its n_exp sweep's sixth trial and the retry of its seventh) differ outside the swept parameter."""
    from acpstudy.reports.collect import config_change

    def trial(n_exp: int, floor: float, config: bool = True) -> optuna.trial.FrozenTrial:
        attrs = {"config": {"n_exp": n_exp, "obs_min_std": floor, "task": {"obs_min_std": floor, "r_max": 3.0},
                            "ppo": {"learning_rate": 3e-4}}} if config else {}
        return optuna.trial.create_trial(value=1.0, user_attrs=attrs)

    first = trial(200, 0.0)
    assert config_change(first, trial(10_000, 0.0), "n_exp") == ""  # only the swept parameter differs
    assert config_change(first, trial(1000, 0.1), "n_exp") == ("obs_min_std 0.1 against 0.0, "
                                                               "task.obs_min_std 0.1 against 0.0")
    assert config_change(first, trial(1000, 0.1, config=False), "n_exp") == ""  # a record without its config
    assert config_change(first, trial(200, 0.0), "ppo.learning_rate") == ""


def test_a_sweep_point_run_twice_counts_its_seeds_once(tmp_path: Path, cache_dir: Path, ip_expert,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    """Two workers of different sampler seeds ran one grid point twice (HumanoidStandup's n_exp
    sweep, 2026-12-24, before the grid order was fixed): the point keeps its first trial's seeds."""
    from acpstudy.reports.collect import collect

    url = f"sqlite:///{tmp_path / 's.db'}"
    assert main(["study", "sweep", "--task", "InvertedPendulum-v5", "--storage", url, "--cache-dir", str(cache_dir),
                 "--over", "n_exp", "--values", "30,300", *QUICK]) == 0
    study = optuna.load_study(study_name="InvertedPendulum-v5-sweep-n_exp", storage=url)
    first = next(t for t in study.trials if t.params["n_exp"] == 30)
    study.add_trial(optuna.create_trial(value=first.value, params=first.params, distributions=first.distributions,
                                        user_attrs=first.user_attrs))
    out = collect(url)
    (sweep,) = out.sweeps
    assert [(v, len(records)) for v, records in sweep.points] == [(30.0, 1), (300.0, 1)]
    assert (f"study InvertedPendulum-v5-sweep-n_exp: trial {len(study.trials) - 1} ran n_exp = 30 again "
            f"(trial {first.number}); left out of the sweep") in out.problems
