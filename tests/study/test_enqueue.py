"""``study enqueue``: one study's trial run as another study's next trial (real SQLite, real PPO
on InvertedPendulum, a few seconds)."""

from __future__ import annotations

from pathlib import Path

import optuna
import pytest

from acpstudy.cli import main
from acpstudy.study import create_study, run_worker


def _waiting(url: str, name: str) -> list[optuna.trial.FrozenTrial]:
    study = optuna.load_study(study_name=name, storage=url)
    return study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.WAITING,))


def test_a_trial_of_one_method_runs_as_a_trial_of_another_s_search(
        tmp_path: Path, quick_spec, cache_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """AP's trial's learning rate becomes ACP's next trial (ACP's own parameters, which AP has no
    value of, keep ACP's defaults) and the worker runs it as one of the study's trials; AP's best,
    its default trial, is the point ACP's default trial ran: nothing is enqueued for it."""
    url = f"sqlite:///{tmp_path / 's.db'}"
    create_study("ip-ap", quick_spec(method="ap", budget=256, **{"eval.every": 128}), storage_url=url,
                 cache_dir=cache_dir)
    run_worker("ip-ap", url, n_trials=2, cache_dir=cache_dir)
    ap = optuna.load_study(study_name="ip-ap", storage=url).trials
    create_study("ip-acp", quick_spec(method="acp", budget=256, **{"eval.every": 128}), storage_url=url,
                 cache_dir=cache_dir)
    run_worker("ip-acp", url, n_trials=1, cache_dir=cache_dir)  # its default trial
    capsys.readouterr()
    enqueue = ["study", "enqueue", "--study", "ip-acp", "--from", "ip-ap", "--storage", url]
    assert ap[0].value == ap[1].value and ap[0].user_attrs["origin"] == "default configuration"
    assert main(enqueue) == 0  # the best: the lowest number of the tie, the default
    lr0 = ap[0].user_attrs["params"]["ppo.learning_rate"]
    assert capsys.readouterr().out.strip() == (f"study ip-acp already holds ip-ap trial 0's point "
                                               f"(ppo.learning_rate={lr0:.4g}); nothing enqueued")
    assert _waiting(url, "ip-acp") == []
    assert main([*enqueue, "--trial", "1"]) == 0
    lr = ap[1].user_attrs["params"]["ppo.learning_rate"]
    assert capsys.readouterr().out.strip() == f"enqueued ip-ap trial 1 in study ip-acp (ppo.learning_rate={lr:.4g})"
    [waiting] = _waiting(url, "ip-acp")
    assert waiting.system_attrs["fixed_params"] == {"ppo.learning_rate": pytest.approx(lr)}
    assert waiting.user_attrs["origin"] == "enqueued from ip-ap trial 1"
    run_worker("ip-acp", url, n_trials=2, cache_dir=cache_dir)
    ran = optuna.load_study(study_name="ip-acp", storage=url).trials[-1]
    assert ran.state == optuna.trial.TrialState.COMPLETE and ran.number == 1
    assert ran.user_attrs["params"]["ppo.learning_rate"] == pytest.approx(lr)
    assert ran.user_attrs["params"]["n_exp"] == 300  # the study's own fixed values stay


def test_a_value_outside_the_study_s_bounds_is_clipped_and_said(
        tmp_path: Path, quick_spec, cache_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    url = f"sqlite:///{tmp_path / 's.db'}"
    for name, method in (("ip-ap", "ap"), ("ip-acp", "acp")):
        create_study(name, quick_spec(method=method, budget=256), storage_url=url, cache_dir=cache_dir)
    ap = optuna.load_study(study_name="ip-ap", storage=url)
    ap.add_trial(optuna.create_trial(value=1.0, user_attrs={"params": {"ppo.learning_rate": 1e-3}}))
    number = ap.trials[-1].number
    capsys.readouterr()
    assert main(["study", "enqueue", "--study", "ip-acp", "--from", "ip-ap", "--trial", str(number),
                 "--storage", url]) == 0
    assert capsys.readouterr().out.strip().endswith("(ppo.learning_rate=0.001; clipped into its bounds: "
                                                    "ppo.learning_rate)")
    waiting = [t for t in _waiting(url, "ip-acp") if t.user_attrs.get("origin", "").startswith("enqueued")]
    assert [t.system_attrs["fixed_params"] for t in waiting] == [{"ppo.learning_rate": 3e-4}]


def test_bad_sources_are_one_line_errors_and_enqueue_nothing(
        tmp_path: Path, quick_spec, cache_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    url = f"sqlite:///{tmp_path / 's.db'}"
    for name, method in (("ip-ap", "ap"), ("ip-acp", "acp")):
        create_study(name, quick_spec(method=method, budget=256), storage_url=url, cache_dir=cache_dir)
    assert main(["study", "create", "--study", "idp-np", "--task", "InvertedDoublePendulum-v5", "--method", "np",
                 "--storage", url, "--defer-expert", "--no-default-trial"]) == 0
    before = len(optuna.load_study(study_name="ip-acp", storage=url).trials)
    capsys.readouterr()
    for argv, message in (
        (["--from", "ip-ap"], "study 'ip-ap' has no COMPLETE trial to carry"),
        (["--from", "ip-ap", "--trial", "7"], "study 'ip-ap' has no trial 7"),
        (["--from", "idp-np"], "study 'idp-np' is of task InvertedDoublePendulum-v5, study 'ip-acp' of "
                               "InvertedPendulum-v5: a trial is carried within one task"),
        (["--from", "ip-nope"], "no study 'ip-nope' in"),
    ):
        assert main(["study", "enqueue", "--study", "ip-acp", "--storage", url, *argv]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and message in err, err
    assert len(optuna.load_study(study_name="ip-acp", storage=url).trials) == before


def test_two_enqueues_of_one_point_at_the_same_moment_leave_one_trial_of_it(
        tmp_path: Path, quick_spec, cache_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Two queues both find the study without the point and both enqueue it: the later trial is
    dropped (FAIL, its reason named), the earlier waits, and the later enqueue says it was second."""
    import acpstudy.study.enqueue as enqueue

    url = f"sqlite:///{tmp_path / 's.db'}"
    for name, method in (("ip-ap", "ap"), ("ip-acp", "acp")):
        create_study(name, quick_spec(method=method, budget=256), storage_url=url, cache_dir=cache_dir)
    ap = optuna.load_study(study_name="ip-ap", storage=url)
    ap.add_trial(optuna.create_trial(value=1.0, user_attrs={"params": {"ppo.learning_rate": 2e-4}}))  # trial 1
    monkeypatch.setattr(enqueue, "_already_there", lambda study, point: False)  # both checks ran before either enqueue
    first = enqueue.enqueue_from("ip-acp", "ip-ap", url)
    second = enqueue.enqueue_from("ip-acp", "ip-ap", url)
    assert not first.duplicate and second.duplicate
    default, kept, dropped = optuna.load_study(study_name="ip-acp", storage=url).trials  # trial 0: the default
    assert (kept.state, dropped.state) == (optuna.trial.TrialState.WAITING, optuna.trial.TrialState.FAIL)
    assert dropped.user_attrs["failure"] == "dropped: a second enqueue of ip-ap trial 1 (trial 1 holds the point)"
    assert kept.system_attrs["fixed_params"] == dropped.system_attrs["fixed_params"]
    assert kept.system_attrs["fixed_params"]["ppo.learning_rate"] == pytest.approx(2e-4)


def test_once_enqueues_nothing_where_the_study_took_a_trial_of_the_source_before(
        tmp_path: Path, quick_spec, cache_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A queue that carries AP's best while AP's search still runs may find a new best later:
    ``--once`` keeps the search at one carried trial."""
    url = f"sqlite:///{tmp_path / 's.db'}"
    for name, method in (("ip-ap", "ap"), ("ip-acp", "acp")):
        create_study(name, quick_spec(method=method, budget=256), storage_url=url, cache_dir=cache_dir)
    ap = optuna.load_study(study_name="ip-ap", storage=url)
    ap.add_trial(optuna.create_trial(value=1.0, user_attrs={"params": {"ppo.learning_rate": 2e-4}}))  # trial 1
    once = ["study", "enqueue", "--study", "ip-acp", "--from", "ip-ap", "--storage", url, "--once"]
    capsys.readouterr()
    assert main(once) == 0
    assert capsys.readouterr().out.startswith("enqueued ip-ap trial 1 in study ip-acp")
    ap.add_trial(optuna.create_trial(value=0.5, user_attrs={"params": {"ppo.learning_rate": 1.5e-4}}))  # a new best
    assert main(once) == 0
    assert capsys.readouterr().out.strip() == ("study ip-acp took a trial of ip-ap before (trial 1, enqueued from "
                                               "ip-ap trial 1); nothing enqueued (--once)")
    assert len(_waiting(url, "ip-acp")) == 2  # its default trial and the one carried
    assert main(once[:-1]) == 0  # without --once the new best is enqueued
    assert capsys.readouterr().out.startswith("enqueued ip-ap trial 2 in study ip-acp")
    assert len(_waiting(url, "ip-acp")) == 3
