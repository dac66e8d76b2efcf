"""benchmarks/seed_sets.py on a real storage: each re-evaluation beside the trial it re-ran (NP on
InvertedPendulum, two seeds and two fresh ones, a few seconds)."""

from __future__ import annotations

import statistics
from pathlib import Path

import optuna
from benchmark_scripts import load_script

from acpstudy.reports.reeval import plan_reevaluations
from acpstudy.study import create_study, run_worker

seed_sets = load_script("seed_sets")


def _n_tot(url: str, study: str, number: int) -> list[float]:
    trial = next(t for t in optuna.load_study(study_name=study, storage=url).trials if t.number == number)
    return [s["n_tot"] for s in trial.user_attrs["per_seed"]]


def test_each_re_evaluation_is_set_beside_its_trial_and_a_second_configuration_makes_a_search(
        tmp_path: Path, quick_spec, cache_dir: Path) -> None:
    url = f"sqlite:///{tmp_path / 's.db'}"
    create_study("ip-np", quick_spec(method="np", budget=256, seeds=(0, 1)), storage_url=url, cache_dir=cache_dir)
    run_worker("ip-np", url, n_trials=1, cache_dir=cache_dir)
    assert plan_reevaluations(url, seeds=(1000, 1001)) == ["ip-np.reeval-t0"]
    assert seed_sets.pairs(url) == ([], ["study ip-np.reeval-t0: no finished re-evaluation of ip-np trial 0 yet"])
    run_worker("ip-np.reeval-t0", url, n_trials=1, cache_dir=cache_dir)
    (pair,), problems = seed_sets.pairs(url)
    assert problems == [] and (pair.task, pair.method, pair.study, pair.trial) == ("InvertedPendulum", "np", "ip-np", 0)
    chosen, fresh = _n_tot(url, "ip-np", 0), _n_tot(url, "ip-np.reeval-t0", 0)
    assert [n for n, _ in pair.chosen] == chosen and [n for n, _ in pair.fresh] == fresh and len(fresh) == 2
    assert pair.ratio == statistics.fmean(fresh) / statistics.fmean(chosen) and not pair.searched
    # a trial of another configuration (a pruned one, as a search's median pruner leaves them)
    # makes ip-np a search; a retry of the same configuration does not
    study = optuna.load_study(study_name="ip-np", storage=url)
    done = study.trials[0]
    space = done.distributions["ppo.learning_rate"]
    other = space.low if done.params["ppo.learning_rate"] != space.low else space.high
    for lr in (done.params["ppo.learning_rate"], other):
        study.add_trial(optuna.create_trial(state=optuna.trial.TrialState.PRUNED,
                                            params={**done.params, "ppo.learning_rate": lr},
                                            distributions=done.distributions, intermediate_values={256: 1.0}))
        (pair,), _ = seed_sets.pairs(url)
        assert pair.searched is (lr == other)
    out = tmp_path / "seed_sets.md"
    seed_sets.main(["--storage", url, "--out", str(out), "--figure", str(tmp_path / "seed-sets")])
    assert (tmp_path / "seed-sets.png").stat().st_size > 0
    text = out.read_text()
    assert "| InvertedPendulum | np | ip-np t0 (search) |" in text
    assert "* searches' best trials (1): fresh / chosen median" in text and "* default passes" not in text
