"""Real worker processes on a real SQLite file: concurrency, SIGKILL, SIGTERM, ``study run``."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import re
import signal
import sqlite3
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import optuna
import pytest
from optuna.trial import TrialState

from acpstudy.cli import main
from acpstudy.objectives import Dimension, SearchSpace
from acpstudy.storage import StorageOptions
from acpstudy.study import create_study, worker_command

pytestmark = pytest.mark.slow

FAST_HEARTBEAT = StorageOptions(heartbeat_interval=1, grace_period=4)
POSTGRES = os.environ.get("ACPSTUDY_TEST_POSTGRES_URL")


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


def _wait_running(name: str, url: str, n: int, timeout: float = 120.0,
                  proc: subprocess.Popen[str] | None = None) -> None:
    """Until ``n`` trials are RUNNING and each has reported its first evaluation: the worker is
    then inside the trial, its heartbeat thread beating (a trial without a heartbeat is never
    found stale)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"exited with {proc.returncode} before a trial ran: {proc.communicate()[0]}")
        study = optuna.load_study(study_name=name, storage=url)
        running = [t for t in study.get_trials(deepcopy=False) if t.state == TrialState.RUNNING]
        if len(running) >= n and all(t.intermediate_values for t in running):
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


@pytest.mark.integration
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
    # ... and the survivor said so, once
    assert out.count(f"trial {failed.number} of kill marked FAIL and re-enqueued (retry 1 of 3): no heartbeat") == 1
    # the retry carries none of the dead run's records: its artifacts are its own
    own = {k for k in retried[0].system_attrs if k.startswith("artifacts:")}
    assert own == {f"artifacts:{i}" for i in retried[0].user_attrs["artifacts"].values()}
    assert not own & {k for k in failed.system_attrs if k.startswith("artifacts:")}


@pytest.mark.integration
def test_sigterm_marks_the_trial_and_stops_cleanly(tmp_path: Path, quick_spec, cache_dir: Path, ip_expert) -> None:
    url = f"sqlite:///{tmp_path / 'term.db'}"
    create_study("term", quick_spec(budget=4096, method="np"), storage_url=url, cache_dir=cache_dir)
    worker = _spawn("term", url, 2, cache_dir, 0)
    _wait_running("term", url, 1)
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
    # a failure attribute only on the failed trial: the retry that completed has none
    study = optuna.load_study(study_name="term", storage=url)
    retry = next(t for t in study.trials if t.system_attrs.get("failed_trial") == failed[0].number)
    assert retry.state == TrialState.COMPLETE and "failure" not in retry.user_attrs, retry.user_attrs
    assert all("failure" not in t.user_attrs for t in study.trials if t.state != TrialState.FAIL)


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


@pytest.mark.integration
def test_a_study_of_the_users_own_task_runs_in_worker_processes(tmp_path: Path, user_task: str,
                                                               cache_dir: Path, capsys) -> None:
    """``module:EnvId``: the workers, other processes, import the user's module as ``study run`` does."""
    url = f"sqlite:///{tmp_path / 'user.db'}"
    rc = main(["study", "run", "--task", user_task, "--method", "np", "--target", "1e9", "--storage", url,
               "--workers", "1", "--n-trials", "1", "--budget", "256", "--seeds", "1", "--fix", "ppo.n_steps=128",
               "--fix", "ppo.batch_size=64", "--fix", "eval.every=128", "--fix", "eval.episodes=2",
               "--cache-dir", str(cache_dir)])
    out = capsys.readouterr().out
    assert rc == 0, out
    (trial,) = optuna.load_study(study_name=f"{user_task}-np", storage=url).trials
    assert trial.state == TrialState.COMPLETE and trial.user_attrs["per_seed"][0]["n_fine"] == 256, out
    assert trial.user_attrs["config"]["task"]["time_limit"] == 123


@pytest.mark.integration
def test_a_no_linger_worker_leaves_while_the_last_trial_runs_elsewhere(tmp_path: Path, quick_spec,
                                                                       cache_dir: Path) -> None:
    """The default worker stays until the last trial, run by another, ends (to retry it if its worker
    dies); ``--no-linger`` leaves at once, so that a queue of studies moves on."""
    url = f"sqlite:///{tmp_path / 'linger.db'}"
    # G_tar out of reach: the one trial runs its whole budget, far longer than the second worker's start
    create_study("linger", quick_spec(budget=200_000, method="np", target=1e9), storage_url=url, cache_dir=cache_dir)
    busy = _spawn("linger", url, 1, cache_dir, 0)
    try:
        _wait_running("linger", url, 1, proc=busy)
        cmd = worker_command("linger", url, n_trials=1, cache_dir=cache_dir, artifacts=None, worker_index=1,
                             options=FAST_HEARTBEAT, linger=False)
        assert cmd[-1] == "--no-linger"
        leaver = subprocess.run(cmd, capture_output=True, text=True, timeout=120,
                                env={**os.environ, "ACPSTUDY_TORCH_THREADS": "1"})
        assert leaver.returncode == 0, leaver.stderr
        assert "worker 1: the last 1 trial(s) of linger run elsewhere; leaving" in leaver.stderr, leaver.stderr
        assert busy.poll() is None and _states("linger", url) == {"RUNNING": 1}  # it left while the trial ran
        (trial,) = optuna.load_study(study_name="linger", storage=url).trials
        assert trial.user_attrs["worker"].endswith(":0")  # and ran nothing
    finally:
        busy.send_signal(signal.SIGTERM)
        busy.communicate(timeout=60)


@pytest.mark.parametrize("stop", ["SIGTERM to study run", "ctrl-C"])
def test_a_stopped_study_run_exits_130_and_stops_its_workers(tmp_path: Path, quick_spec, cache_dir: Path,
                                                               stop: str) -> None:
    """A deliberate stop is not an error: exit 130 (it was 1 with 'workers exited with [130, 130]')."""
    url = f"sqlite:///{tmp_path / 'run.db'}"
    # G_tar out of reach: every trial runs its whole budget (NP needs no expert)
    create_study("run", quick_spec(budget=16384, method="np", target=1e9), storage_url=url, cache_dir=cache_dir)
    cmd = [sys.executable, "-m", "acpstudy", "study", "run", "--study", "run", "--storage", url, "--workers", "2",
           "--n-trials", "4", "--cache-dir", str(cache_dir)]
    # As in a terminal's foreground job, SIGINT is not ignored: a test run started in the background
    # by a non-interactive shell inherits SIGINT ignored (POSIX), and so would `study run`.
    parent = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                              env={**os.environ, "ACPSTUDY_TORCH_THREADS": "1"}, start_new_session=True,
                              preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    _wait_running("run", url, 1, proc=parent)
    if stop == "ctrl-C":
        os.killpg(parent.pid, signal.SIGINT)  # a terminal's ctrl-C reaches the whole process group
    else:
        parent.send_signal(signal.SIGTERM)  # to the parent alone, as `kill PID` or a service manager does
    out = parent.communicate(timeout=120)[0]
    assert parent.returncode == 130, out
    assert "acpstudy: error" not in out and "Traceback" not in out, out
    assert "the same command resumes the study" in out, out
    # without a terminal, `study run` said how far it was (no progress bar there)
    assert re.search(r"^study run: 0/4 trials finished, [12] running, 0 failed", out, re.M), out
    states = _states("run", url)  # the workers were stopped: their trials failed and were re-enqueued
    assert "RUNNING" not in states and states.get("FAIL", 0) >= 1 and states.get("WAITING", 0) >= 1, (states, out)
    alive = subprocess.run(["pgrep", "-s", str(parent.pid)], capture_output=True, text=True).stdout.split()
    assert alive == [], f"orphaned workers {alive}"


def _worker_lines(out: str) -> list[tuple[int, str]]:
    """(trial number, state) of every 'worker i: trial N STATE ...' line a worker printed."""
    found = re.findall(r"^worker \d+: trial (\d+) ([A-Z]+)", out, flags=re.MULTILINE)
    return [(int(n), state) for n, state in found]


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _wait_until_blocked(procs: list[subprocess.Popen[str]], timeout: float = 180.0) -> None:
    """Until every worker has stopped using CPU: started, and waiting on the locked trial table
    (with eight trials WAITING a worker has nothing else to wait for)."""
    deadline = time.monotonic() + timeout
    before = [_cpu_seconds(p.pid) for p in procs]
    quiet = 0
    while time.monotonic() < deadline and all(p.poll() is None for p in procs):
        time.sleep(0.5)
        now = [_cpu_seconds(p.pid) for p in procs]
        quiet = quiet + 1 if now == before else 0
        if quiet >= 3:
            return
        before = now


@contextlib.contextmanager
def _trials_locked(url: str) -> Iterator[None]:
    """Hold the trial table's write lock, so that the workers all pop at the same instant once it
    is released: readers go on, every worker reads trial 0 WAITING, and all then want to write."""
    if url.startswith("sqlite:///"):
        conn = sqlite3.connect(url[len("sqlite:///"):], isolation_level=None)
        conn.execute("BEGIN IMMEDIATE")
        try:
            yield
        finally:
            conn.execute("COMMIT")
            conn.close()
    else:
        import psycopg

        with psycopg.connect(url) as pg:
            pg.execute("LOCK TABLE trials IN EXCLUSIVE MODE")  # blocks SELECT ... FOR UPDATE, not reads
            yield


def _run_enqueued_trials_exactly_once(url: str, name: str, quick_spec, cache_dir: Path, artifacts: Path) -> None:
    # NP needs no expert; a trial is a second or two. Trial 0 is the default configuration; seven
    # more copies of it are enqueued, as `study run` re-enqueues interrupted trials.
    study, _ = create_study(name, quick_spec(method="np", budget=256), storage_url=url, artifacts=str(artifacts),
                            cache_dir=cache_dir)
    point = study.trials[0].system_attrs["fixed_params"]
    for _ in range(7):
        study.enqueue_trial(point, skip_if_exists=False)
    with _trials_locked(url):
        # no worker dies here: a grace period a loaded machine cannot miss (4 s could be, and a
        # trial failed as stale would be retried under a new number)
        options = StorageOptions(heartbeat_interval=2, grace_period=120)
        procs = [subprocess.Popen(worker_command(name, url, n_trials=8, cache_dir=cache_dir,
                                                 artifacts=str(artifacts), worker_index=i, options=options),
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                  env={**os.environ, "ACPSTUDY_TORCH_THREADS": "1"})
                 for i in range(4)]
        _wait_until_blocked(procs)
    outs = [p.communicate(timeout=600)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0, 0, 0], outs
    ran = sorted(n for out in outs for n, _ in _worker_lines(out))
    assert ran == list(range(8)), ("every enqueued trial runs exactly once", outs)
    trials = optuna.load_study(study_name=name, storage=url).trials
    assert [t.state for t in trials] == [TrialState.COMPLETE] * 8  # nothing extra was sampled
    for t in trials:  # one run's artifacts per trial, not those of a duplicate too
        records = [k for k in t.system_attrs if k.startswith("artifacts:")]
        assert len(records) == len(t.user_attrs["artifacts"]) >= 1, (t.number, records)


def test_enqueued_trials_run_exactly_once_on_sqlite(tmp_path: Path, quick_spec, cache_dir: Path) -> None:
    """Optuna pops a WAITING trial with SELECT ... FOR UPDATE, which SQLite ignores (Optuna
    #4621): four workers on eight enqueued trials ran some twice, and a loser crashed with
    'Cannot tell a COMPLETE trial'."""
    _run_enqueued_trials_exactly_once(f"sqlite:///{tmp_path / 'once.db'}", "once", quick_spec, cache_dir,
                                      tmp_path / "artifacts")


@pytest.mark.postgres
@pytest.mark.skipif(POSTGRES is None, reason="ACPSTUDY_TEST_POSTGRES_URL is not set: no PostgreSQL server to test "
                    "against")
def test_enqueued_trials_run_exactly_once_on_postgresql(tmp_path: Path, quick_spec, cache_dir: Path) -> None:
    assert POSTGRES is not None
    name = f"once-{uuid.uuid4().hex[:10]}"
    try:
        _run_enqueued_trials_exactly_once(POSTGRES, name, quick_spec, cache_dir, tmp_path / "artifacts")
    finally:
        with contextlib.suppress(KeyError):
            optuna.delete_study(study_name=name, storage=POSTGRES)


def test_a_worker_stops_after_three_failed_trials_in_a_row(tmp_path: Path, quick_spec, cache_dir: Path) -> None:
    """Failed trials do not count toward --n-trials: a worker whose every trial fails (a missing
    package, a broken range) ran forever. Here every trial's PPO gets n_epochs <= 0."""
    url = f"sqlite:///{tmp_path / 'fail.db'}"
    spec = quick_spec(method="np")
    space = SearchSpace((Dimension("ppo.n_epochs", "int", -5, 0),), spec.space.fixed)
    create_study("fail", dataclasses.replace(spec, space=space), storage_url=url, build_expert=False)
    cmd = worker_command("fail", url, n_trials=5, cache_dir=cache_dir, artifacts=None, worker_index=0,
                         options=FAST_HEARTBEAT)
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120,
                          env={**os.environ, "ACPSTUDY_TORCH_THREADS": "1"})
    assert proc.returncode == 2, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("acpstudy: error: worker 0: 3 trials in a row failed (trials 0, 1, 2; "
                           "last: ConfigError:"), last
    assert _states("fail", url) == {"FAIL": 3}
