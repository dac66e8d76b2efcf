"""A Table I cell from several tuning studies of one task and method (a default pass and a search
beside it): real SQLite studies of NP on InvertedPendulum, a few seconds."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import optuna

from acpstudy.reports.collect import collect
from acpstudy.reports.reeval import plan_reevaluations
from acpstudy.study import StudySpec, create_study, run_worker


def test_a_search_beside_the_default_pass_counts_in_the_cells_trials(tmp_path: Path, quick_spec,
                                                                     cache_dir: Path) -> None:
    """A search gets a study of its own (a study's space cannot change); the cell is the better of
    the two and counts the trials of both."""
    url = f"sqlite:///{tmp_path / 's.db'}"
    spec = quick_spec(method="np", budget=256)
    for name, trials in (("ip-np", 1), ("ip-np-search", 2)):
        create_study(name, spec, storage_url=url, cache_dir=cache_dir)
        run_worker(name, url, n_trials=trials, cache_dir=cache_dir)
    cell = collect(url).results[("InvertedPendulum-v5", "np")]
    assert cell.trials == 3  # 1 + 2, not the chosen study's own count
    assert cell.study in ("ip-np", "ip-np-search") and not cell.reevaluated
    search = optuna.load_study(study_name="ip-np-search", storage=url)
    done = search.trials[0]  # a pruned trial was given to the search too: it counts
    search.add_trial(optuna.create_trial(state=optuna.trial.TrialState.PRUNED, params=done.params,
                                         distributions=done.distributions, intermediate_values={256: 1.0}))
    assert collect(url).results[("InvertedPendulum-v5", "np")].trials == 4


def test_a_study_that_ran_to_another_g_tar_is_left_out_of_its_task_s_row(tmp_path: Path, quick_spec,
                                                                        cache_dir: Path) -> None:
    """A registry target changed after a study ran (Pusher's, 2026-12-17): the table compares the
    task's methods at its current G_tar and names the study it left out."""
    url = f"sqlite:///{tmp_path / 's.db'}"
    for name, target in (("ip-np", None), ("ip-np-before", 900.0)):
        create_study(name, quick_spec(method="np", budget=256, target=target), storage_url=url, cache_dir=cache_dir)
        run_worker(name, url, n_trials=1, cache_dir=cache_dir)
    out = collect(url)
    cell = out.results[("InvertedPendulum-v5", "np")]
    assert cell.study == "ip-np" and cell.trials == 1 and cell.target == 950.0
    assert "ip-np-before" not in out.studies
    assert ("study ip-np-before: ran to G_tar 900, not InvertedPendulum-v5's current 950; left out of the tables"
            in out.problems)


def test_a_superseded_study_stays_in_the_storage_and_out_of_the_tables(tmp_path: Path, quick_spec,
                                                                     cache_dir: Path) -> None:
    """A task default changed after a default pass ran (Pusher's observation floor, 2026-12-19):
    the old study, marked superseded, is neither the cell nor counted in its trials."""
    import optuna

    from acpstudy.study.names import SUPERSEDED_ATTR

    url = f"sqlite:///{tmp_path / 's.db'}"
    for name in ("ip-np-old", "ip-np"):
        create_study(name, quick_spec(method="np", budget=256), storage_url=url, cache_dir=cache_dir)
        run_worker(name, url, n_trials=1, cache_dir=cache_dir)
    assert collect(url).results[("InvertedPendulum-v5", "np")].trials == 2
    optuna.load_study(study_name="ip-np-old", storage=url).set_user_attr(SUPERSEDED_ATTR, "ran without the floor")
    out = collect(url)
    cell = out.results[("InvertedPendulum-v5", "np")]
    assert cell.study == "ip-np" and cell.trials == 1 and "ip-np-old" not in out.studies
    assert "study ip-np-old: superseded (ran without the floor); left out of the tables" in out.problems
    assert len(optuna.load_study(study_name="ip-np-old", storage=url).trials) == 1  # nothing deleted
    # asked for another task, the storage names none of InvertedPendulum's studies, only what is
    # missing (export's one-line error; it was the superseded note of a task nobody asked for)
    other = collect(url, tasks=["Hopper-v5"])
    assert not other.studies and other.problems[0] == (f"no studies of Hopper-v5 in {other.storage} "
                                                       "(its tasks: InvertedPendulum-v5)")
    assert not [p for p in other.problems if "ip-np" in p]
    assert "study ip-np-old: superseded (ran without the floor); left out of the tables" in collect(
        url, tasks=["InvertedPendulum-v5"]).problems


def test_a_shortfall_study_s_misses_count_at_their_budget_in_the_tables(tmp_path: Path, quick_spec,
                                                                      cache_dir: Path) -> None:
    """Under ``--miss-value shortfall`` a miss's objective value is its budget-rule value plus
    the shortfall's share of the budget (to rank a search's misses); Table I's penalised mean must
    still count it at n_exp + n_rol + budget, or a searched cell would look worse than it is."""
    import dataclasses

    url = f"sqlite:///{tmp_path / 's.db'}"
    spec = dataclasses.replace(quick_spec(method="np", budget=256), miss_value="shortfall")
    create_study("ip-np-search", spec, storage_url=url, cache_dir=cache_dir)
    run_worker("ip-np-search", url, n_trials=1, cache_dir=cache_dir)
    cell = collect(url).results[("InvertedPendulum-v5", "np")]
    (seed,) = cell.per_seed
    assert not seed.reached and cell.budget == 256  # NP does not balance in 256 steps
    assert seed.value is not None and seed.value > seed.n_exp + seed.n_rol + 256  # the shortfall's extra
    assert cell.penalised() == [seed.n_exp + seed.n_rol + 256]


def test_the_best_trial_of_a_search_with_sampler_options_is_re_evaluated(tmp_path: Path, quick_spec,
                                                                         cache_dir: Path) -> None:
    """A search's TPE and median-pruner options (``table1.sh``'s searches) are not carried into the
    re-evaluation, whose sampler is random: RandomSampler has no ``n_startup_trials``."""
    url = f"sqlite:///{tmp_path / 's.db'}"
    spec = dataclasses.replace(quick_spec(method="np", budget=256), sampler="tpe",
                               sampler_options={"n_startup_trials": 4}, pruner="median",
                               pruner_options={"n_warmup_steps": 512})
    create_study("ip-np-search", spec, storage_url=url, cache_dir=cache_dir)
    run_worker("ip-np-search", url, n_trials=1, cache_dir=cache_dir)
    assert plan_reevaluations(url, seeds=(1000,)) == ["ip-np-search.reeval-t0"]
    reeval = StudySpec.from_dict(optuna.load_study(study_name="ip-np-search.reeval-t0", storage=url)
                                 .user_attrs["acpstudy.spec"])
    assert (reeval.sampler, reeval.sampler_options, reeval.pruner, reeval.pruner_options) == ("random", {}, "none", {})
    assert reeval.seeds == (1000,) and reeval.purpose == "reeval"


def test_a_study_that_learned_from_another_expert_is_left_out_of_its_task_s_row(
        tmp_path: Path, quick_spec, cache_dir: Path, ip_demos, monkeypatch) -> None:
    """AP beside the default pass with the user's own demonstrations in one storage: the row
    compares its methods on the bank's expert, and names the study it left out; with no bank
    expert of the task to decide, the row keeps both and says that it mixes them."""
    url = f"sqlite:///{tmp_path / 's.db'}"
    demos = ip_demos.save(tmp_path / "mine.npz")
    for name, demos_file in (("ip-ap", None), ("ip-ap-mine", demos)):
        create_study(name, quick_spec(budget=256), storage_url=url, cache_dir=cache_dir, demos_file=demos_file)
        run_worker(name, url, n_trials=1, cache_dir=cache_dir)
    out = collect(url)
    cell = out.results[("InvertedPendulum-v5", "ap")]
    assert cell.study == "ip-ap" and cell.trials == 1 and "ip-ap-mine" not in out.studies
    left_out = [p for p in out.problems if p.startswith("study ip-ap-mine: learned from the demonstrations ")]
    assert len(left_out) == 1 and "not InvertedPendulum-v5's bank ppo expert e2f4b253825f" in left_out[0]
    for bank in (str(tmp_path / "empty-bank"), "none"):
        monkeypatch.setenv("ACPSTUDY_EXPERT_BANK", bank)
        out = collect(url)
        assert out.results[("InvertedPendulum-v5", "ap")].trials == 2 and "ip-ap-mine" in out.studies
        assert any(p.startswith("InvertedPendulum-v5: its studies learned from 2 experts (demonstrations ")
                   and p.endswith("; ppo expert e2f4b253825f); its row mixes them") for p in out.problems)


def test_a_re_evaluation_under_another_configuration_is_named_and_not_used(tmp_path: Path, quick_spec,
                                                                          cache_dir: Path) -> None:
    """A task default that changes between a search and its re-evaluation (Pusher's observation floor,
    2026-12-19) makes the re-evaluation another configuration's result: the cell keeps the search
    trial and names why; a re-evaluation that ran the same configuration is the cell's numbers."""
    import sqlite3

    url = f"sqlite:///{tmp_path / 's.db'}"
    create_study("ip-np", quick_spec(method="np", budget=256), storage_url=url, cache_dir=cache_dir)
    run_worker("ip-np", url, n_trials=1, cache_dir=cache_dir)
    assert plan_reevaluations(url, seeds=(1000,)) == ["ip-np.reeval-t0"]
    with sqlite3.connect(tmp_path / "s.db") as src, sqlite3.connect(tmp_path / "drift.db") as dst:
        src.backup(dst)  # the storage as it stands (its WAL included): the same search, twice
    source = optuna.load_study(study_name="ip-np", storage=url).trials[0]
    config = source.user_attrs["config"]

    def reevaluated(storage: str, config: dict[str, object]) -> optuna.trial.FrozenTrial:
        """The re-evaluation's trial as a worker would store it, with ``config`` recorded."""
        return optuna.load_study(study_name="ip-np.reeval-t0", storage=storage).add_trial(optuna.create_trial(
            value=source.value, params=source.params, distributions=source.distributions,
            user_attrs={**source.user_attrs, "config": config}))

    reevaluated(url, config)
    cell = collect(url).results[("InvertedPendulum-v5", "np")]
    assert cell.reevaluated and cell.source == "ip-np.reeval-t0"
    drift = f"sqlite:///{tmp_path / 'drift.db'}"
    reevaluated(drift, {**config, "obs_min_std": 0.25})
    out = collect(drift)
    cell = out.results[("InvertedPendulum-v5", "np")]
    assert not cell.reevaluated and cell.source == "ip-np"
    assert (f"study ip-np.reeval-t0: ran another configuration than trial 0 of ip-np (obs_min_std 0.25 against "
            f"{config.get('obs_min_std')}); not a re-evaluation of it, using the search trial") in out.problems
