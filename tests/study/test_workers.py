"""Real worker processes on a real SQLite file: concurrency, SIGKILL, SIGTERM, ``study run``."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import optuna
import pytest
from optuna.trial import TrialState

from acpstudy.cli import main
from acpstudy.storage import StorageOptions
from acpstudy.study import create_study, worker_command

pytestmark = pytest.mark.slow

FAST_HEARTBEAT = StorageOptions(heartbeat_interval=1, grace_period=4)


def _spawn(name: str, url: str, n_trials: int, cache_dir: Path, index: int) -> subprocess.Popen[str]:
    cmd = worker_command(name, url, n_trials=n_trials, cache_dir=cache_dir, artifacts=None, worker_index=index,
                         options=FAST_HEARTBEAT)
    env = {**os.environ, "ACPSTUDY_TORCH_THREADS": "1"}
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)


def _states(name: str, url: str) -> dict[str, int]:
    study = optuna.load_study(study_name=name, storage=url)
    out: dict[str, int] = {}
    for t in study.get_trials(deepcopy=False):
        out[t.state.name] = out.get(t.state.name, 0) + 1
    return out


def _wait_running(name: str, url: str, n: int, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if _states(name, url).get("RUNNING", 0) >= n:
            return
        time.sleep(0.2)
    raise AssertionError(f"fewer than {n} trials RUNNING after {timeout} s: {_states(name, url)}")


def test_four_workers_share_one_sqlite_file(tmp_path: Path, quick_spec, cache_dir: Path, ip_expert) -> None:
    url = f"sqlite:///{tmp_path / 'four.db'}"
    create_study("four", quick_spec(), storage_url=url, cache_dir=cache_dir)
    procs = [_spawn("four", url, 8, cache_dir, i) for i in range(4)]
    outs = [p.communicate(timeout=600)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0, 0, 0], outs
    assert not any("database is locked" in out for out in outs), outs
    states = _states("four", url)
    assert states.get("COMPLETE") == 8 and "FAIL" not in states and "RUNNING" not in states, states
    workers = {t.user_attrs["worker"] for t in optuna.load_study(study_name="four", storage=url).trials}
    assert len(workers) >= 3  # the trials were spread over the workers


def test_a_killed_worker_leaves_no_trial_running(tmp_path: Path, quick_spec, cache_dir: Path, ip_expert) -> None:
    url = f"sqlite:///{tmp_path / 'kill.db'}"
    # NP does not reach G_tar within 4096 steps (it needs ~10k): every trial runs its whole budget,
    # several seconds, long enough to kill
    create_study("kill", quick_spec(budget=4096, method="np"), storage_url=url, cache_dir=cache_dir)
    # the survivor starts once the victim is mid-trial: waiting for two trials RUNNING at once raced
    # (on a loaded machine one worker finished every trial before the other had imported torch)
    victim = _spawn("kill", url, 3, cache_dir, 0)
    _wait_running("kill", url, 1)
    survivor = _spawn("kill", url, 3, cache_dir, 1)
    time.sleep(1.0)
    victim.send_signal(signal.SIGKILL)
    victim.wait(timeout=30)
    out = survivor.communicate(timeout=600)[0]
    assert survivor.returncode == 0, out
    study = optuna.load_study(study_name="kill", storage=url)
    states = _states("kill", url)
    assert states.get("COMPLETE") == 3 and "RUNNING" not in states, states
    assert states.get("FAIL") == 1, states  # the killed worker's trial ...
    failed = next(t for t in study.trials if t.state == TrialState.FAIL)
    retried = [t for t in study.trials if t.system_attrs.get("failed_trial") == failed.number]
    assert len(retried) == 1 and retried[0].state == TrialState.COMPLETE  # ... was retried by the survivor
    assert retried[0].params == failed.params


def test_sigterm_marks_the_trial_and_stops_cleanly(tmp_path: Path, quick_spec, cache_dir: Path, ip_expert) -> None:
    url = f"sqlite:///{tmp_path / 'term.db'}"
    create_study("term", quick_spec(budget=4096, method="np"), storage_url=url, cache_dir=cache_dir)
    worker = _spawn("term", url, 2, cache_dir, 0)
    _wait_running("term", url, 1)
    time.sleep(1.0)
    worker.send_signal(signal.SIGTERM)
    out = worker.communicate(timeout=60)[0]
    assert worker.returncode == 130, out
    assert "Traceback" not in out and "marked FAIL and re-enqueued" in out
    study = optuna.load_study(study_name="term", storage=url)
    failed = [t for t in study.trials if t.state == TrialState.FAIL]
    assert len(failed) == 1 and "interrupted" in failed[0].user_attrs["failure"]
    waiting = [t for t in study.trials if t.state == TrialState.WAITING]
    assert len(waiting) == 1 and waiting[0].params == failed[0].params
    # the study resumes where it stopped: the retry is run first
    again = _spawn("term", url, 2, cache_dir, 1)
    assert again.wait(timeout=600) == 0
    states = _states("term", url)
    assert states.get("COMPLETE") == 2 and "WAITING" not in states and "RUNNING" not in states, states


def test_study_run_with_two_workers(tmp_path: Path, cache_dir: Path, ip_expert, capsys: pytest.CaptureFixture[str],
                                    monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)  # the default storage, sqlite:///acpstudy.db, lands here
    quick = ["--fix", "n_exp=300", "--fix", "bc.epochs=20", "--fix", "eval.episodes=5", "--fix", "eval.every=256",
             "--budget", "1024", "--seeds", "1", "--range", "n_rol=100:300", "--fix", "critic.epochs=20"]
    rc = main(["study", "run", "--task", "InvertedPendulum-v5", "--method", "acp", "--workers", "2", "--n-trials", "4",
               "--cache-dir", str(cache_dir), *quick])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "trials: complete 4" in out and "best: trial" in out
    study = optuna.load_study(study_name="InvertedPendulum-v5-acp", storage="sqlite:///acpstudy.db")
    done = [t for t in study.trials if t.state == TrialState.COMPLETE]
    assert len(done) == 4 and len({t.user_attrs["worker"] for t in done}) == 2  # both workers were busy
    best = study.best_trial
    seed = best.user_attrs["per_seed"][0]
    assert seed["n_tot"] == seed["n_exp"] + seed["n_rol"] + seed["n_fro"] + seed["n_fine"]
    assert best.value == pytest.approx(best.user_attrs["n_tot"]) or not best.user_attrs["reached"]
    assert (tmp_path / "acpstudy-artifacts").is_dir() and best.user_attrs["artifacts"]["seed0/model.zip"]
    # the stock optuna CLI reads the study
    optuna_cli = Path(sys.executable).with_name("optuna")
    proc = subprocess.run([str(optuna_cli), "trials", "--study-name", "InvertedPendulum-v5-acp", "--storage",
                           "sqlite:///acpstudy.db", "-f", "json"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert len(json.loads(proc.stdout)) == 4


def test_sigterm_to_study_run_stops_its_workers(tmp_path: Path, quick_spec, cache_dir: Path, ip_expert) -> None:
    url = f"sqlite:///{tmp_path / 'run.db'}"
    # G_tar out of reach: every trial runs its whole budget (NP needs no expert)
    create_study("run", quick_spec(budget=16384, method="np", target=1e9), storage_url=url, cache_dir=cache_dir)
    cmd = [sys.executable, "-m", "acpstudy", "study", "run", "--study", "run", "--task", "InvertedPendulum-v5",
           "--method", "np", "--storage", url, "--workers", "2", "--n-trials", "4", "--cache-dir", str(cache_dir)]
    parent = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                              env={**os.environ, "ACPSTUDY_TORCH_THREADS": "1"}, start_new_session=True)
    _wait_running("run", url, 1)
    time.sleep(1.0)
    parent.send_signal(signal.SIGTERM)  # to the parent alone, as `kill PID` or a service manager does
    out = parent.communicate(timeout=120)[0]
    assert parent.returncode != 0, out
    states = _states("run", url)  # the workers were stopped: their trials failed and were re-enqueued
    assert "RUNNING" not in states and states.get("FAIL", 0) >= 1 and states.get("WAITING", 0) >= 1, (states, out)
    alive = subprocess.run(["pgrep", "-s", str(parent.pid)], capture_output=True, text=True).stdout.split()
    assert alive == [], f"orphaned workers {alive}"
