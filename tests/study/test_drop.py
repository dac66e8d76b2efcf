"""``study drop``: a waiting trial ended as FAIL with its reason, on a real SQLite file, a journal
file and (with ACPSTUDY_TEST_POSTGRES_URL) a real PostgreSQL server; nothing else changes, and on
the RDB storages a trial a worker takes meanwhile is left to it."""

from __future__ import annotations

import contextlib
import os
import uuid
from collections.abc import Iterator
from pathlib import Path

import optuna
import pytest
from optuna.trial import TrialState

import acpstudy.study.drop as drop
from acpstudy.cli import main
from acpstudy.errors import ConfigError
from acpstudy.storage import open_storage
from acpstudy.study import create_study

POSTGRES = os.environ.get("ACPSTUDY_TEST_POSTGRES_URL")


@pytest.fixture(params=["sqlite", "postgresql", "journal"])
def storage(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[tuple[str, str]]:
    """(URL, a fresh study name) on each real storage."""
    name = f"drop-{uuid.uuid4().hex[:8]}"
    if request.param in ("sqlite", "journal"):
        yield (f"sqlite:///{tmp_path / 'drop.db'}" if request.param == "sqlite"
               else f"journal:///{tmp_path / 'drop.log'}"), name
        return
    if POSTGRES is None:
        pytest.skip("ACPSTUDY_TEST_POSTGRES_URL is not set: no PostgreSQL server to test against")
    yield POSTGRES, name
    with contextlib.suppress(KeyError):
        optuna.delete_study(study_name=name, storage=POSTGRES)


def _trials(url: str, name: str) -> list[optuna.trial.FrozenTrial]:
    storage = open_storage(url, heartbeat=False, create=False, write=False)  # journal:/// too
    return optuna.load_study(study_name=name, storage=storage).get_trials(deepcopy=False)


def test_a_waiting_trial_is_dropped_with_its_reason_and_left_out_of_the_idle_hint(
        storage: tuple[str, str], quick_spec, cache_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    url, name = storage
    study, _ = create_study(name, quick_spec(method="np"), storage_url=url, cache_dir=cache_dir)
    study.enqueue_trial({"ppo.learning_rate": 2e-4})  # trial 1 waits beside the default trial 0
    assert main(["study", "list", "--storage", url]) == 0
    before = capsys.readouterr().out
    assert f"{name}: 2 waiting trial(s), no worker running" in before and "--trial N (N: 0, 1)" in before
    assert main(["study", "status", "--storage", url, "--study", name]) == 0
    assert "waiting: trial(s) 0, 1 (the study's next worker runs them;" in capsys.readouterr().out
    assert main(["study", "drop", "--storage", url, "--study", name, "--trial", "0", "--reason", "superseded"]) == 0
    assert f"dropped trial 0 of study {name}: WAITING -> FAIL (dropped: superseded)" in capsys.readouterr().out
    assert main(["study", "status", "--storage", url, "--study", name]) == 0
    assert "waiting: trial(s) 1 (" in capsys.readouterr().out
    first, second = _trials(url, name)
    assert first.state == TrialState.FAIL and first.user_attrs["failure"] == "dropped: superseded"
    assert first.datetime_complete is not None and first.system_attrs["fixed_params"]  # it says what it was
    assert second.state == TrialState.WAITING and "failure" not in second.user_attrs  # the other one waits on
    assert second.system_attrs["fixed_params"] == {"ppo.learning_rate": 2e-4}
    assert main(["study", "list", "--storage", url]) == 0
    out = capsys.readouterr().out
    assert f"{name}: 1 waiting trial(s), no worker running" in out
    assert f"to drop one: acpstudy study drop --storage {url} --study {name} --trial 1\n" in out


def test_what_is_not_a_waiting_trial_is_a_one_line_error_and_nothing_changes(
        storage: tuple[str, str], quick_spec, cache_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    url, name = storage
    study, _ = create_study(name, quick_spec(method="np"), storage_url=url, cache_dir=cache_dir)
    ran = study.ask()  # trial 0, the default, now RUNNING
    done = study.ask()
    study.tell(done, 1.0)  # trial 1 COMPLETE
    before = [(t.state, dict(t.user_attrs)) for t in _trials(url, name)]
    for argv, message in (
        (["--trial", "0"], f"trial 0 of study {name!r} is RUNNING, not WAITING: only a waiting trial is dropped"),
        (["--trial", "1"], f"trial 1 of study {name!r} is COMPLETE, not WAITING"),
        (["--trial", "9"], f"study {name!r} has no trial 9 (its trials are 0-1)"),
        (["--trial", "0", "--study", "no-such-study"], "no study 'no-such-study' in"),
    ):
        assert main(["study", "drop", "--storage", url, "--study", name, *argv]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and message in err, err
    assert [(t.state, dict(t.user_attrs)) for t in _trials(url, name)] == before
    assert ran.number == 0


def test_a_trial_a_worker_takes_meanwhile_is_left_running(
        storage: tuple[str, str], quick_spec, cache_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The worker pops the trial between drop's check and its write: the write changes nothing."""
    url, name = storage
    if url.startswith("journal:"):
        pytest.skip("a journal storage has no transaction: drop uses Optuna's own calls there")
    create_study(name, quick_spec(method="np"), storage_url=url, cache_dir=cache_dir)
    real = drop.rdb_backend

    def popped_first(storage_: object) -> object:
        (trial,) = _trials(url, name)
        worker = optuna.load_study(study_name=name, storage=url)
        assert worker._storage.set_trial_state_values(trial._trial_id, TrialState.RUNNING)  # a worker's pop
        return real(storage_)

    monkeypatch.setattr(drop, "rdb_backend", popped_first)
    with pytest.raises(ConfigError, match="was taken by a worker meanwhile: it runs, nothing was dropped"):
        drop.drop_waiting(name, url, 0, "superseded")
    (trial,) = _trials(url, name)
    assert trial.state == TrialState.RUNNING and "failure" not in trial.user_attrs
