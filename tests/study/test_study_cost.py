"""``benchmarks/study_cost.py``: what a storage's studies cost, on real SQLite studies of NP on
InvertedPendulum (a few seconds each): a dead worker's trial ends at its last heartbeat, a study
recreated by ``more_seeds.py`` keeps the replaced trial's run time, checkpoints count in flight,
a re-evaluation's in its own row."""

from __future__ import annotations

import datetime as dt
import json
from dataclasses import replace
from pathlib import Path

import optuna
from benchmark_scripts import load_script as _script
from optuna.trial import TrialState

from acpstudy.study import create_study, run_worker


def test_a_trial_left_running_ends_at_its_last_heartbeat(tmp_path: Path, quick_spec, cache_dir: Path) -> None:
    """A worker that died leaves its trial RUNNING until a later worker marks it FAIL, a session or
    days later: its run time is up to its last heartbeat, not up to then."""
    cost = _script("study_cost")
    url = f"sqlite:///{tmp_path / 's.db'}"
    create_study("ip-np", quick_spec(method="np", budget=256), storage_url=url, cache_dir=cache_dir)
    run_worker("ip-np", url, n_trials=1, cache_dir=cache_dir)  # COMPLETE, with heartbeats
    storage = optuna.storages.RDBStorage(url)
    study = optuna.load_study(study_name="ip-np", storage=storage)
    (done,) = study.trials
    now = dt.datetime.now()
    left = optuna.trial.create_trial(state=TrialState.FAIL, params=done.params, distributions=done.distributions,
                                     user_attrs={"worker": "vm:1:0", "wall_seconds": 0.0})
    left.datetime_start, left.datetime_complete = now - dt.timedelta(hours=1), now + dt.timedelta(hours=30)
    study.add_trial(left)
    dead = study.trials[-1]
    storage.record_heartbeat(dead._trial_id)  # its last beat: now, an hour into the trial
    beats = cost.last_heartbeats(storage, study.trials)
    assert set(beats) == {done._trial_id, dead._trial_id}
    own = (done.datetime_complete - done.datetime_start).total_seconds()
    worked = cost.study_rows(study, beats)["worked"] - own
    assert abs(worked - 3600) < 60
    assert cost.study_rows(study, {})["worked"] - own > 30 * 3600  # without the beat: the day and more


def test_a_recreated_study_keeps_the_replaced_trials_run_time(tmp_path: Path, quick_spec, cache_dir: Path) -> None:
    cost, more = _script("study_cost"), _script("more_seeds")
    url = f"sqlite:///{tmp_path / 's.db'}"
    create_study("ip-np", quick_spec(method="np", budget=256), storage_url=url, cache_dir=cache_dir)
    run_worker("ip-np", url, n_trials=1, cache_dir=cache_dir)
    (old,) = optuna.load_study(study_name="ip-np", storage=url).trials
    elapsed = (old.datetime_complete - old.datetime_start).total_seconds()
    seed0 = sum(old.user_attrs["per_seed"][0]["wall_seconds"].values())
    more.more_seeds(url, "ip-np", 2)
    study = optuna.load_study(study_name="ip-np", storage=url)
    (waiting,) = study.trials
    assert waiting.user_attrs["resumed"]["elapsed_seconds"] == elapsed
    row = cost.study_rows(study, {})
    # in progress: its finished seed counts, and the time that ran it, though that trial is gone
    assert (row["in progress"], row["seed runs"], row["trials"]) == (1, 1, 0)
    assert row["compute"] == seed0 and row["worked"] == elapsed
    run_worker("ip-np", url, n_trials=1, cache_dir=cache_dir)
    study = optuna.load_study(study_name="ip-np", storage=url)
    (new,) = study.trials
    row = cost.study_rows(study, {})
    assert (row["in progress"], row["seed runs"], row["trials"]) == (0, 2, 1)
    assert row["worked"] == elapsed + (new.datetime_complete - new.datetime_start).total_seconds()
    assert row["worked"] >= row["compute"] > seed0


def test_checkpoints_count_in_flight_and_studies_of_one_method_add_up(tmp_path: Path, quick_spec,
                                                                      cache_dir: Path) -> None:
    cost, more = _script("study_cost"), _script("more_seeds")
    url = f"sqlite:///{tmp_path / 's.db'}"
    create_study("ip-np", quick_spec(method="np", budget=256), storage_url=url, cache_dir=cache_dir)
    run_worker("ip-np", url, n_trials=1, cache_dir=cache_dir)
    more.more_seeds(url, "ip-np", 2)
    # a second study of the same task and method (a search beside the default pass): one row for both
    create_study("ip-np-search", quick_spec(method="np", budget=256), storage_url=url, cache_dir=cache_dir)
    run_worker("ip-np-search", url, n_trials=1, cache_dir=cache_dir)
    folder = tmp_path / "checkpoints" / "InvertedPendulum-v5-np-seed1-0123456789abcdef"
    folder.mkdir(parents=True)
    (folder / "state.json").write_text(json.dumps({"wall_seconds": 1800.0, "steps": 128}))
    # a re-evaluation in progress beside them (its trial waiting): its fresh seed's checkpoint is its own
    reeval = replace(quick_spec(method="np", budget=256, seeds=(1000, 1001)), purpose="reeval")
    create_study("ip-np.reeval-t0", reeval, storage_url=url, cache_dir=cache_dir)
    for name, hours in (("InvertedPendulum-v5-np-seed1000-fedcba9876543210", 0.25),
                        ("Hopper-v5-np-seed0-0123456789abcdef", 0.25),  # no such study here
                        ("InvertedPendulum-v5-np-seed7-0123456789abcdef", 0.25)):  # a seed none of them runs
        (tmp_path / "checkpoints" / name).mkdir()
        (tmp_path / "checkpoints" / name / "state.json").write_text(json.dumps({"wall_seconds": hours * 3600}))
    out = tmp_path / "cost.md"
    cost.main(["--storage", url, "--checkpoints", str(folder.parent), "--out", str(out)])
    rows = {}
    for line in out.read_text().splitlines():
        if line.startswith("| InvertedPendulum-v5 | np"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            rows[cells[1]] = cells
    assert set(rows) == {"np *", "np (reeval) *"}
    assert rows["np *"][7] == "0.50"  # in flight: the checkpoint's half hour
    assert (rows["np *"][2], rows["np *"][3]) == ("1", "2")  # the search's trial; its seed and the one carried
    assert rows["np (reeval) *"][2:4] == ["0", "0"] and rows["np (reeval) *"][7] == "0.25"
    assert out.read_text().splitlines()[-1] == (
        "Checkpoints of no single study in progress (not counted): Hopper-v5-np-seed0-0123456789abcdef, "
        "InvertedPendulum-v5-np-seed7-0123456789abcdef.")
