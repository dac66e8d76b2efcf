"""Creating, resuming and inspecting studies; bad input writes nothing."""

from __future__ import annotations

import json
import os
from dataclasses import replace
from pathlib import Path

import optuna
import pytest

from acpstudy.cli import main
from acpstudy.errors import ConfigError
from acpstudy.objectives import Shortfall
from acpstudy.study import SPEC_ATTR, StudySpec, create_study, make_pruner, make_sampler, run_worker, study_status
from acpstudy.study.names import EXPERT_ATTR


def test_a_study_describes_itself_and_resumes(tmp_path: Path, quick_spec, cache_dir: Path, ip_expert) -> None:
    url = f"sqlite:///{tmp_path / 's.db'}"
    spec = quick_spec()
    study, created = create_study("ip-ap", spec, storage_url=url, cache_dir=cache_dir)
    assert created and StudySpec.from_dict(study.user_attrs[SPEC_ATTR]) == spec
    # the expert was built (here: found in the cache) once and stored as a study artifact
    assert study.user_attrs[EXPERT_ATTR]["info"]["cache_key"] == ip_expert.info.cache_key
    artifacts = tmp_path / "s-artifacts"
    assert artifacts.is_dir() and any(artifacts.iterdir())
    again, created = create_study("ip-ap", spec, storage_url=url, cache_dir=cache_dir)
    assert not created and again._study_id == study._study_id
    # a plain Optuna study: Optuna alone reads it
    loaded = optuna.load_study(study_name="ip-ap", storage=url)
    assert loaded.user_attrs[SPEC_ATTR]["task"] == "InvertedPendulum-v5"


def test_a_study_another_process_creates_between_the_check_and_the_creation_is_resumed(
        tmp_path: Path, quick_spec, monkeypatch: pytest.MonkeyPatch) -> None:
    """Two queues of table1.sh planned the same re-evaluation at the same second: the second one's
    Optuna create_study raised DuplicatedStudyError, and its whole task entry stopped with rc 1."""
    from acpstudy.study import service

    url = f"sqlite:///{tmp_path / 's.db'}"
    spec = quick_spec()
    first, _ = create_study("ip-ap", spec, storage_url=url, build_expert=False)
    monkeypatch.setattr(service, "_study_names", lambda storage: set())  # its check ran before that
    again, created = create_study("ip-ap", spec, storage_url=url, build_expert=False)
    assert not created and again._study_id == first._study_id
    assert len(optuna.get_all_study_names(url)) == 1 and len(again.trials) == 1  # the default trial, once
    with pytest.raises(ConfigError, match="exists with other settings"):  # compared as any existing one
        create_study("ip-ap", replace(spec, budget=spec.budget + 1), storage_url=url, build_expert=False)


def test_another_task_method_or_direction_is_refused(tmp_path: Path, quick_spec, cache_dir: Path) -> None:
    url = f"sqlite:///{tmp_path / 's.db'}"
    create_study("s", quick_spec(), storage_url=url, cache_dir=cache_dir)
    before = _contents(url)
    with pytest.raises(ConfigError, match="exists for task InvertedPendulum-v5, method ap"):
        create_study("s", quick_spec(method="np"), storage_url=url, cache_dir=cache_dir)
    assert _contents(url) == before  # the refused create wrote nothing
    optuna.create_study(study_name="max", storage=url, direction="maximize")
    with pytest.raises(ConfigError, match="exists with direction maximize, not minimize"):
        create_study("max", quick_spec(), storage_url=url, cache_dir=cache_dir)
    assert StudySpec.from_dict(optuna.load_study(study_name="s", storage=url).user_attrs[SPEC_ATTR]).method == "ap"


def _contents(url: str) -> list[tuple[str, dict[str, object], list[tuple[int, str, dict[str, object]]]]]:
    """What a storage holds, study by study (the SQLite file's bytes say nothing in WAL mode: a
    write may sit in the -wal file)."""
    out = []
    for s in optuna.get_all_study_summaries(url):
        trials = optuna.load_study(study_name=s.study_name, storage=url).get_trials(deepcopy=False)
        out.append((s.study_name, dict(s.user_attrs), [(t.number, t.state.name, dict(t.user_attrs)) for t in trials]))
    return out


def _cli_error(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


@pytest.mark.parametrize(("extra", "message"), [
    (["--sampler", "annealing"], "unknown sampler 'annealing'"),
    (["--pruner", "wilcoxon2"], "unknown pruner 'wilcoxon2'"),
    (["--range", "ppo.learning_rate=1e-3:1e-5"], "inverted or empty bounds"),
    (["--range", "ppo.learning_rate=abc"], "expected LOW:HIGH"),
    (["--fix", "bc.epochz=3"], "unknown parameter 'bc.epochz'"),
    (["--method", "acp", "--fix", "tau=5000"], "tau"),
    (["--method", "np", "--search", "ppo.learning_rate,n_rol"], "--search n_rol: not a searched dimension of np"),
    (["--sampler-option", "n_startup_trails=4"], "sampler tpe with options {'n_startup_trails': 4}: "),
    (["--sampler-option", "n_startup_trials"], "--sampler-option expects NAME=VALUE"),
    (["--pruner", "median", "--pruner-option", "n_warmup_steps=-1"], "pruner median with options"),
    (["--sampler", "random", "--sampler-option", "multivariate=true"], "sampler random with options"),
])
def test_bad_study_input_writes_nothing(capsys: pytest.CaptureFixture[str], tmp_path: Path, extra: list[str],
                                        message: str) -> None:
    db = tmp_path / "new.db"
    argv = ["study", "create", "--task", "InvertedPendulum-v5", "--storage", f"sqlite:///{db}", "--defer-expert"]
    err = _cli_error(capsys, argv + extra)
    assert message in err
    assert not db.exists()  # nothing was written, not even an empty database


@pytest.mark.parametrize(("storage", "message"), [
    ("not-a-url", "malformed storage URL 'not-a-url'"),
    ("postgresql://postgres@127.0.0.1:1/test", "cannot connect to 'postgresql://postgres@127.0.0.1:1/test'"),
])
def test_bad_storages(capsys: pytest.CaptureFixture[str], storage: str, message: str) -> None:
    err = _cli_error(capsys, ["study", "create", "--task", "InvertedPendulum-v5", "--storage", storage,
                              "--defer-expert"])
    assert message in err


def test_existing_study_of_another_method_via_cli(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                                  cache_dir: Path) -> None:
    url = f"sqlite:///{tmp_path / 's.db'}"
    base = ["study", "create", "--study", "x", "--task", "InvertedPendulum-v5", "--storage", url, "--defer-expert"]
    assert main([*base, "--method", "np"]) == 0
    capsys.readouterr()
    err = _cli_error(capsys, [*base, "--method", "acp"])
    assert "exists for task InvertedPendulum-v5, method np" in err
    assert main(["study", "list", "--storage", url, "--json"]) == 0
    assert [s["method"] for s in json.loads(capsys.readouterr().out)] == ["np"]


def test_list_counts_trials_by_state_and_names_waiting_ones_nobody_runs(capsys: pytest.CaptureFixture[str],
                                                                        tmp_path: Path) -> None:
    """A retry or an enqueued trial waits until a worker of its study runs; ``study list`` says which
    studies hold such trials with no worker on them, and the command that runs them."""
    url = f"sqlite:///{tmp_path / 's.db'}"
    for name in ("idle", "busy"):
        assert main(["study", "create", "--study", name, "--task", "InvertedPendulum-v5", "--method", "np",
                     "--storage", url, "--defer-expert", "--no-default-trial"]) == 0
        study = optuna.load_study(study_name=name, storage=url)
        study.add_trial(optuna.create_trial(value=1.0, params={}, distributions={}))
        study.enqueue_trial({})
    optuna.load_study(study_name="busy", storage=url).ask()  # takes the waiting trial: RUNNING
    capsys.readouterr()
    assert main(["study", "list", "--storage", url, "--json"]) == 0
    rows = {r["name"]: r for r in json.loads(capsys.readouterr().out)}
    assert [rows["idle"][k] for k in ("trials", "finished", "running", "waiting", "failed")] == [2, 1, 0, 1, 0]
    assert rows["idle"]["waiting_trials"] == [1] and rows["busy"]["waiting_trials"] == []
    assert [rows["busy"][k] for k in ("trials", "running", "waiting")] == [2, 1, 0]
    assert main(["study", "list", "--storage", url]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].split() == ["study", "task", "method", "purpose", "trials", "finished", "running", "waiting",
                              "failed"]
    hints = [line for line in out if "waiting trial" in line]
    assert hints == [f"idle: 1 waiting trial(s), no worker running; to run them: acpstudy worker --storage {url} "
                     f"--study idle --n-trials 2; to drop one: acpstudy study drop --storage {url} --study idle "
                     "--trial 1"]


def test_config_file_and_status(capsys: pytest.CaptureFixture[str], tmp_path: Path, cache_dir: Path,
                                ip_expert) -> None:
    url = f"sqlite:///{tmp_path / 's.db'}"
    cfg = tmp_path / "study.yaml"
    cfg.write_text(
        "task: InvertedPendulum-v5\nmethod: ap\nstudy: cfg\nseeds: 1\nbudget: 512\nsampler: random\n"
        f"storage: {url}\n"
        "fix: {n_exp: 300, bc.epochs: 20, eval.every: 256, eval.episodes: 5, ppo.n_steps: 32, ppo.batch_size: 32,"
        " ppo.n_epochs: 5, ppo.gamma: 0.999, ppo.gae_lambda: 0.9, ppo.clip_range: 0.4, ppo.ent_coef: 0.0,"
        " ppo.vf_coef: 0.2, ppo.max_grad_norm: 0.3, bc.learning_rate: 0.001, bc.batch_size: 64}\n"
        "range: {ppo.learning_rate: [0.0001, 0.0003]}\n")
    assert main(["study", "create", "--config", str(cfg), "--cache-dir", str(cache_dir)]) == 0
    capsys.readouterr()
    report = run_worker("cfg", url, n_trials=2, cache_dir=cache_dir)
    assert report.trials == 2 and not report.interrupted
    status = study_status("cfg", url)
    assert status.counts["COMPLETE"] == 2 and status.best is not None
    assert status.best["per_seed"][0]["n_exp"] == 300
    assert main(["study", "status", "--study", "cfg", "--storage", url]) == 0
    out = capsys.readouterr().out
    assert "trials: complete 2" in out and "best: trial" in out and "n_fine" in out
    err = _cli_error(capsys, ["study", "status", "--study", "cgf", "--storage", url])
    assert "no study 'cgf'" in err and "did you mean cfg" in err


def test_workers_read_the_study_demonstrations_from_their_own_artifact_store(
    tmp_path: Path, quick_spec, cache_dir: Path, ip_demos
) -> None:
    """A study created with ``--demos`` on one machine, worked on from another that mounts the
    artifact store elsewhere (``--artifacts``): the worker fetches the demonstrations there."""
    url = f"sqlite:///{tmp_path / 's.db'}"
    demos = ip_demos.save(tmp_path / "demos.npz")
    created_at = tmp_path / "store-on-creator"
    create_study("demos", quick_spec(), storage_url=url, artifacts=str(created_at), demos_file=demos,
                 build_expert=False, cache_dir=cache_dir)
    mounted_at = created_at.rename(tmp_path / "store-on-worker")
    report = run_worker("demos", url, n_trials=1, cache_dir=tmp_path / "worker-cache", artifacts=str(mounted_at))
    trial = optuna.load_study(study_name="demos", storage=url).trials[0]
    assert report.trials == 1 and trial.state is optuna.trial.TrialState.COMPLETE, trial.user_attrs.get("failure")
    assert trial.user_attrs["per_seed"][0]["n_exp"] == 300  # the study's n_exp, taken from the given file


@pytest.mark.parametrize("method", ["acp", "pirl", "np"])
@pytest.mark.parametrize("env_id", ["InvertedPendulum-v5", "InvertedDoublePendulum-v5"])
def test_the_first_trial_runs_the_default_configuration(tmp_path: Path, method: str, env_id: str) -> None:
    """A new study's trial 0 is the pipeline's default (the zoo's PPO hyperparameters, Table I's
    n_exp, the task's τ): every reparametrised dimension maps back to its true default value."""
    from acpstudy.methods import get_method
    from acpstudy.objectives import Objective, search_space
    from acpstudy.objectives.objective import resolve_tau
    from acpstudy.params import make_config
    from acpstudy.tasks import get_task

    task = get_task(env_id)
    spec = StudySpec(task=env_id, method=method, space=search_space(method, task), budget=50_000)
    url = f"sqlite:///{tmp_path / 's.db'}"
    study, _ = create_study("d", spec, storage_url=url, build_expert=False)
    trial = study.ask()
    assert trial.number == 0 and trial.user_attrs["origin"] == "default configuration"
    objective = Objective(
        task=task, method=method, seeds=(0,), budget=spec.budget, space=spec.space, cache_dir=tmp_path
    )
    params = resolve_tau(spec.space.sample(trial), task, spec.space)
    variant = get_method(method)
    default = make_config(task, variant.method, params={"budget": spec.budget, **variant.switches}).to_dict()
    ran = objective.config_for(params, seed=0).to_dict()
    assert _close(ran, default)
    # the second trial is the sampler's
    assert study.ask().number == 1 and "origin" not in study.trials[1].user_attrs


def _close(a: object, b: object) -> bool:
    if isinstance(a, dict) and isinstance(b, dict):
        assert a.keys() == b.keys()
        return all(_close(a[k], b[k]) for k in a)
    if isinstance(a, float) or isinstance(b, float):
        assert a == pytest.approx(b, rel=1e-9), (a, b)
        return True
    assert a == b, (a, b)
    return True


def test_no_default_trial_and_grid_studies_start_with_the_sampler(tmp_path: Path, quick_spec) -> None:
    url = f"sqlite:///{tmp_path / 's.db'}"
    study, _ = create_study("off", replace(quick_spec(), default_trial=False), storage_url=url, build_expert=False)
    assert study.trials == []
    study, _ = create_study("on", quick_spec(), storage_url=url, build_expert=False)
    assert [t.state.name for t in study.trials] == ["WAITING"]


def test_the_median_pruner_waits_for_five_evaluations(quick_spec) -> None:
    """Step 0 evaluates the untrained (NP) or just pretrained policy: no verdict on a trial there."""
    from acpstudy.study import make_pruner

    spec = replace(quick_spec(), pruner="median")
    study = optuna.create_study(pruner=make_pruner(spec))
    for _ in range(5):  # five finished trials that were far ahead (G_tar - return = 0)
        t = study.ask()
        for step in range(0, 10 * spec.eval_every, spec.eval_every):
            t.report(0.0, step)
        study.tell(t, 1000.0)
    behind = study.ask()
    for step in range(0, 5 * spec.eval_every, spec.eval_every):
        behind.report(900.0, step)
        assert not behind.should_prune(), step
    behind.report(900.0, 5 * spec.eval_every)
    assert behind.should_prune()


# -- an existing study with other settings (issue 13) --------------------------------------------


def test_changed_settings_on_an_existing_study_are_refused_by_name(capsys: pytest.CaptureFixture[str],
                                                                   tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 's.db'}"
    base = ["study", "create", "--study", "x", "--task", "InvertedPendulum-v5", "--method", "np", "--storage", url,
            "--defer-expert", "--budget", "5000"]
    assert main([*base, "--seeds", "1"]) == 0
    capsys.readouterr()
    spec = lambda: optuna.load_study(study_name="x", storage=url).user_attrs[SPEC_ATTR]  # noqa: E731
    before = spec()
    err = _cli_error(capsys, [*base, "--seeds", "2", "--fix", "ppo.n_epochs=5"])
    assert ("study 'x' exists with other settings: seeds [0] -> [0, 1]; searched ppo.n_epochs [1, 20] (int) -> "
            "(not searched); fixed ppo.n_epochs (not fixed) -> 5 (seeds, space cannot change once trials ran") in err
    err = _cli_error(capsys, [*base, "--seeds", "1", "--sampler", "random"])
    assert "sampler 'tpe' -> 'random'" in err and "pass --update" in err
    err = _cli_error(capsys, [*base, "--seeds", "2", "--update"])
    assert "seeds [0] -> [0, 1]" in err and "seeds cannot change" in err
    assert spec() == before  # nothing was written
    assert main([*base, "--seeds", "1", "--sampler", "random", "--pruner", "median", "--update"]) == 0
    assert "study x updated in" in capsys.readouterr().out
    assert (spec()["sampler"], spec()["pruner"], spec()["seeds"]) == ("random", "median", [0])
    assert main([*base, "--seeds", "1", "--sampler", "random", "--pruner", "median"]) == 0  # the same: resumed
    assert "exists, resumed" in capsys.readouterr().out


def test_sampler_options_reach_the_sampler_and_can_be_updated(capsys: pytest.CaptureFixture[str],
                                                              tmp_path: Path) -> None:
    """An 8-trial search is random sampling under TPE's default 10 start-up trials; the option
    lets TPE steer sooner, and an existing study takes it with --update (it steers, it does not
    change what a trial's value means)."""
    url = f"sqlite:///{tmp_path / 's.db'}"
    base = ["study", "create", "--study", "x", "--task", "InvertedPendulum-v5", "--method", "np", "--storage", url,
            "--defer-expert", "--seeds", "1", "--budget", "5000"]
    assert main(base) == 0
    err = _cli_error(capsys, [*base, "--sampler-option", "n_startup_trials=4"])
    assert "sampler_options {} -> {'n_startup_trials': 4}" in err and "pass --update" in err
    assert main([*base, "--sampler-option", "n_startup_trials=4", "--pruner-option", "n_warmup_steps=0",
                 "--pruner", "median", "--update"]) == 0
    stored = StudySpec.from_dict(optuna.load_study(study_name="x", storage=url).user_attrs[SPEC_ATTR])
    assert stored.sampler_options == {"n_startup_trials": 4} and stored.pruner_options == {"n_warmup_steps": 0}
    sampler, pruner = make_sampler(stored, seed=0), make_pruner(stored)
    assert sampler._n_startup_trials == 4 and pruner._n_warmup_steps == 0


# -- read-only and corrupted files (issue 13) ----------------------------------------------------


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


@pytest.mark.parametrize("how", ["mode", "immutable"])
def test_a_read_only_storage_file_is_one_line_and_untouched(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                                           how: str) -> None:
    import shutil
    import subprocess

    folder = tmp_path / "ro"
    folder.mkdir()
    db = folder / "s.db"
    url = f"sqlite:///{db}"
    create = ["study", "create", "--study", "x", "--task", "InvertedPendulum-v5", "--method", "np", "--storage", url,
              "--defer-expert", "--seeds", "1", "--budget", "256", "--artifacts", str(tmp_path / "artifacts")]
    assert main(create) == 0
    optuna.load_study(study_name="x", storage=url)._storage._backend.engine.dispose()  # type: ignore[attr-defined]
    capsys.readouterr()
    # root ignores permission bits, so a mode-0444 file is refused on its bits; chattr +i makes
    # the file truly unwritable even for root (SQLite itself then fails at the first write)
    if how == "immutable":
        if shutil.which("chattr") is None or subprocess.run(["chattr", "+i", str(db)]).returncode != 0:
            pytest.skip("chattr +i is not available here")
    else:
        db.chmod(0o444)
    try:
        before = _snapshot(folder)
        for argv in (create, ["worker", "--study", "x", "--storage", url, "--n-trials", "1"],
                     ["study", "run", "--study", "x", "--storage", url, "--n-trials", "1"]):
            err = _cli_error(capsys, argv)
            assert err.startswith(f"acpstudy: error: cannot write to '{url}': the file is read-only"), err
        assert _snapshot(folder) == before  # no trial, no -wal or -shm file
        assert main(["study", "status", "--study", "x", "--storage", url]) == 0  # reading still works
        assert "trials: waiting 1" in capsys.readouterr().out
    finally:
        if how == "immutable":
            subprocess.run(["chattr", "-i", str(db)], check=True)


@pytest.mark.parametrize("damage", ["text", "truncated"])
def test_a_corrupted_storage_file_is_one_line_and_untouched(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                                           damage: str) -> None:
    folder = tmp_path / "bad"
    folder.mkdir()
    db = folder / "s.db"
    url = f"sqlite:///{db}"
    if damage == "text":
        db.write_text("not a database\n")
    else:
        assert main(["study", "create", "--study", "x", "--task", "InvertedPendulum-v5", "--method", "np",
                     "--storage", url, "--defer-expert"]) == 0
        data = db.read_bytes()
        db.write_bytes(data[: len(data) // 2])
        for extra in folder.glob("s.db-*"):
            extra.unlink()
    capsys.readouterr()
    before = _snapshot(folder)
    for argv in (["study", "status", "--study", "x", "--storage", url],
                 ["study", "create", "--study", "x", "--task", "InvertedPendulum-v5", "--method", "np",
                  "--storage", url, "--defer-expert"],
                 ["export", "--storage", url, "--no-reeval", "--out", str(tmp_path / "report")]):
        err = _cli_error(capsys, argv)
        assert err.startswith(f"acpstudy: error: cannot open '{url}': "), err
        assert "a corrupted or non-SQLite file?" in err
    assert _snapshot(folder) == before and not (tmp_path / "report").exists()


# -- status reads what it needs (issue 13) -------------------------------------------------------


def test_status_and_collect_read_only_the_best_trial_in_full(tmp_path: Path, quick_spec) -> None:
    """Old status loaded every trial with its attributes (1 GB at 10,000 trials); now counts,
    times and the best trial alone. Peak Python memory tells which."""
    import tracemalloc

    from acpstudy.reports.collect import collect

    url = f"sqlite:///{tmp_path / 'big.db'}"
    study, _ = create_study("big", quick_spec(method="np"), storage_url=url, build_expert=False)
    curve = {"seed": 0, "steps": list(range(0, 1_000_000, 1000)), "mean": [123.4567] * 1000, "std": [1.2345] * 1000}
    dist = optuna.distributions.FloatDistribution(1e-4, 3e-4, log=True)
    seed = {"seed": 0, "n_exp": 0, "n_rol": 0, "n_fro": 0, "n_fine": 1, "n_tot": 1, "reached": True,
            "final_return": 1.0, "wall_seconds": {"finetune": 3000.0, "evaluation": 600.0}}
    study.add_trials([
        optuna.create_trial(value=1000.0 + i, params={"ppo.learning_rate": 2e-4}, distributions={"ppo.learning_rate":
                            dist}, user_attrs={"curves": [curve] * 3, "per_seed": [seed] * (1 + i % 2), "params": {}})
        for i in range(120)  # 120 trials of ~100 kB of curves each
    ])
    for read in (lambda: study_status("big", url), lambda: collect(url)):
        tracemalloc.start()
        read()
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert peak < 4e6, f"{peak / 1e6:.1f} MB: the trials were loaded"
    status = study_status("big", url)
    assert status.counts["COMPLETE"] == 120 and status.counts["WAITING"] == 1 and status.best["number"] == 1
    # the seeds' recorded seconds (a retry's carried seeds among them), not the trials' start to end (0 s here)
    assert status.mean_trial_seconds == pytest.approx(3600 * 1.5)
    assert collect(url).results[("InvertedPendulum-v5", "np")].trial == 1


def test_status_names_the_seeds_a_waiting_retry_carries(tmp_path: Path, quick_spec, cache_dir: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    """A study stopped between seeds: nothing COMPLETE yet, but its retry waits with seed 0."""
    from optuna.trial import TrialState

    from acpstudy.study.retry import RetryStaleTrial

    url = f"sqlite:///{tmp_path / 's.db'}"
    create_study("carry", quick_spec(method="np", budget=256, seeds=(0, 1)), storage_url=url, cache_dir=cache_dir)
    run_worker("carry", url, n_trials=1, cache_dir=cache_dir)
    study = optuna.load_study(study_name="carry", storage=url)
    (done,) = study.trials
    keep = {k: done.user_attrs[k] for k in ("config", "params")}
    study.add_trial(optuna.trial.create_trial(
        state=TrialState.FAIL, params=done.params, distributions=done.distributions,
        user_attrs={**keep, "per_seed": done.user_attrs["per_seed"][:1], "curves": done.user_attrs["curves"][:1]}))
    RetryStaleTrial(max_retry=None)(study, study.trials[1], reason="a stop (test)", stopped=True)
    reached = int(done.user_attrs["per_seed"][0]["reached"])
    assert study_status("carry", url).carried == [{"number": 2, "state": "WAITING", "seeds": [0], "reached": reached}]
    assert main(["study", "status", "--study", "carry", "--storage", url]) == 0
    assert (f"waiting: trial 2 carries seed(s) 0 of a stopped run ({reached} reached); to run: seed(s) 1"
            in capsys.readouterr().out)



def test_status_shows_where_a_running_trial_s_seed_is(tmp_path: Path, quick_spec, cache_dir: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """A worker on another machine says, through the storage, which seed it runs and how far it is;
    the record goes once the trial's seeds are done and is not carried into a retry."""
    from acpstudy.formatting import format_status
    from acpstudy.objectives import objective
    from acpstudy.objectives.objective import RESULT_ATTRS

    url = f"sqlite:///{tmp_path / 's.db'}"
    create_study("flight", quick_spec(method="np", budget=512, seeds=(0, 1)), storage_url=url, cache_dir=cache_dir)
    monkeypatch.setattr(objective, "PROGRESS_EVERY", 0.0)  # every evaluation writes it
    seen: list[tuple[dict, str]] = []
    report = optuna.Trial.report

    def report_and_look(self: optuna.Trial, value: float, step: int) -> None:
        status = study_status("flight", url)  # what another process reads mid-seed
        seen.append((status.running[0]["in_flight"], format_status(status)))
        report(self, value, step)

    monkeypatch.setattr(optuna.Trial, "report", report_and_look)
    run_worker("flight", url, n_trials=1, cache_dir=cache_dir)
    assert seen, "the trial reported no evaluation"
    seeds = [f["seed"] for f, _ in seen]
    assert seeds == sorted(seeds) and set(seeds) == {0, 1}
    last, text = seen[-1]
    assert last["steps"] > 0 and isinstance(last["return"], float)
    assert f"seed 1 at {last['steps']:,} of 512 steps, return {last['return']:,.1f}" in text
    (done,) = optuna.load_study(study_name="flight", storage=url).trials
    assert done.user_attrs["in_flight"] is None and "in_flight" in RESULT_ATTRS


# -- the artifact folder, from any working directory (issue 13) ------------------------------------


@pytest.mark.slow  # worker processes in other folders (about 13 s here)
def test_the_artifact_folder_is_found_from_any_working_directory(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                                 quick_spec, cache_dir: Path) -> None:
    import socket
    import subprocess
    import sys
    import time
    import urllib.request

    from acpstudy.storage import ARTIFACTS_ATTR, artifact_store

    here, elsewhere = tmp_path / "here", tmp_path / "elsewhere"
    here.mkdir()
    elsewhere.mkdir()
    monkeypatch.chdir(here)
    study, _ = create_study("a", quick_spec(method="np", budget=256), storage_url="sqlite:///a.db",
                            build_expert=False)
    assert study.user_attrs[ARTIFACTS_ATTR] == str(here / "a-artifacts")  # absolute, not 'a-artifacts'
    artifact = here / "note.txt"
    artifact.write_text("hello")
    artifact_id = optuna.artifacts.upload_artifact(artifact_store=artifact_store("a-artifacts"),
                                                   file_path=str(artifact), study_or_trial=study)
    monkeypatch.chdir(elsewhere)
    url = f"sqlite:///{here / 'a.db'}"
    env = {**os.environ, "ACPSTUDY_TORCH_THREADS": "1"}
    # a worker started in another folder stores its trial's models in the study's folder
    proc = subprocess.run([sys.executable, "-m", "acpstudy", "worker", "--study", "a", "--storage", url,
                           "--n-trials", "1", "--cache-dir", str(cache_dir)], cwd=elsewhere, env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    trial = optuna.load_study(study_name="a", storage=url).trials[0]
    assert trial.state == optuna.trial.TrialState.COMPLETE, proc.stderr
    assert all((here / "a-artifacts" / i).is_file() for i in trial.user_attrs["artifacts"].values())
    # and the dashboard started there serves the study's artifacts
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    dash = subprocess.Popen([sys.executable, "-m", "acpstudy", "dashboard", "--storage", url, "--port", str(port)],
                            cwd=elsewhere, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline, body = time.monotonic() + 60, None
        while body is None and time.monotonic() < deadline and dash.poll() is None:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/artifacts/{study._study_id}/{artifact_id}",
                                            timeout=5) as r:
                    body = r.read()
            except OSError:
                time.sleep(0.3)  # not listening yet
        assert body == b"hello"
    finally:
        dash.terminate()
        dash.wait(timeout=30)
    assert sorted(p.name for p in elsewhere.iterdir()) == []  # no empty artifact folder left here


def test_an_older_study_s_relative_artifact_folder_is_found_beside_its_storage(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from acpstudy.storage import resolve_artifact_location

    (tmp_path / "c1-artifacts").mkdir()
    monkeypatch.chdir(tmp_path.parent)
    url = f"sqlite:///{tmp_path / 'c1.db'}"
    assert resolve_artifact_location("c1-artifacts", url) == str(tmp_path / "c1-artifacts")
    assert resolve_artifact_location("s3://bucket", url) == "s3://bucket"


# -- what the dashboard shows (issue 13) ---------------------------------------------------------


def test_the_dashboard_names_the_objective_and_shows_true_values(tmp_path: Path, ip_task, cache_dir: Path) -> None:
    from acpstudy.objectives import SearchSpace, search_space

    url = f"sqlite:///{tmp_path / 's.db'}"
    space = search_space("np", ip_task, fixed={"eval.every": 256, "eval.episodes": 5})
    space = SearchSpace(tuple(d for d in space.dimensions if d.name in ("ppo.gamma", "ppo.n_steps")), space.fixed)
    spec = StudySpec(task=ip_task.env_id, method="np", space=space, seeds=(0,), budget=256)
    create_study("named", spec, storage_url=url, build_expert=False)
    run_worker("named", url, n_trials=1, cache_dir=cache_dir)
    study = optuna.load_study(study_name="named", storage=url)
    assert study.metric_names == ["n_tot"]  # not "Objective 0"
    t = study.trials[0]
    assert t.user_attrs["ppo.gamma"] == pytest.approx(1 - t.params["one_minus_ppo.gamma"])
    assert t.user_attrs["ppo.n_steps"] == 2 ** t.params["log2_ppo.n_steps"]


# -- a committed storage on another machine: its artifact folder stayed behind ---------------------


def test_a_study_resumed_without_its_artifact_folder_uses_the_same_shipped_expert(
    tmp_path: Path, quick_spec, cache_dir: Path, ip_expert
) -> None:
    import shutil

    from acpstudy.errors import ExpertError
    from acpstudy.study import ensure_expert

    url = f"sqlite:///{tmp_path / 's.db'}"
    spec = quick_spec()
    study, _ = create_study("moved", spec, storage_url=url, cache_dir=cache_dir)
    recorded = study.user_attrs[EXPERT_ATTR]
    assert recorded["info"]["source"].startswith("bank:")  # the shipped InvertedPendulum expert
    shutil.rmtree(tmp_path / "s-artifacts")  # what a fresh clone of a committed storage looks like
    fresh_cache = tmp_path / "fresh-cache"
    expert = ensure_expert(study, spec, cache_dir=fresh_cache)
    assert expert.info.file_sha256 == recorded["info"]["file_sha256"] == ip_expert.info.file_sha256
    # an expert the bank does not hold (another sha256) is a one-line error, never another expert
    study.set_user_attr(EXPERT_ATTR, {**recorded, "info": {**recorded["info"], "file_sha256": "0" * 64}})
    with pytest.raises(ExpertError, match="is missing from the artifact store and no shipped expert") as err:
        ensure_expert(study, spec, cache_dir=fresh_cache)
    assert "\n" not in str(err.value)


# -- misses ranked by shortfall ------------------------------------------------------------------


def test_a_shortfall_study_stores_its_rule_and_older_studies_keep_the_budget_rule(
        capsys: pytest.CaptureFixture[str], tmp_path: Path, quick_spec) -> None:
    from acpstudy.experts.targets import task_trivial_return

    url = f"sqlite:///{tmp_path / 's.db'}"
    assert main(["study", "create", "--study", "short", "--task", "InvertedPendulum-v5", "--method", "ap",
                 "--storage", url, "--defer-expert", "--miss-value", "shortfall"]) == 0
    spec = StudySpec.from_dict(optuna.load_study(study_name="short", storage=url).user_attrs[SPEC_ATTR])
    assert spec.miss_value == "shortfall"
    capsys.readouterr()
    assert main(["study", "status", "--study", "short", "--storage", url]) == 0
    assert "misses ranked by their shortfall" in capsys.readouterr().out
    task = spec.task_spec()
    assert spec.shortfall() == Shortfall(target=task.target_return, r0=task_trivial_return(task))  # what workers use
    # a study stored before the option existed reads as the budget rule, and nothing differs
    stored = replace(spec, miss_value="budget").to_dict()
    del stored["miss_value"]
    old = StudySpec.from_dict(stored)
    assert old.miss_value == "budget" and old.shortfall() is None
    assert not old.differences(replace(spec, miss_value="budget"))
    assert [k for k, _ in old.differences(spec)] == ["miss_value"]  # what a value means cannot change
    err = _cli_error(capsys, ["study", "create", "--task", "InvertedPendulum-v5", "--storage", url,
                              "--defer-expert", "--miss-value", "nearest"])
    assert "--miss-value" in err and "nearest" in err
    with pytest.raises(ConfigError, match="unknown miss value 'nearest'"):
        replace(quick_spec(), miss_value="nearest")


def test_the_idle_hint_never_prints_a_password_and_says_where_it_is_left_out() -> None:
    """The hint is a command to copy; with a password in the storage URL it shows ``***`` and says so,
    and a URL without one is printed as given, with no note."""
    from acpstudy.study.drop import idle_retries as _idle_retries

    row = {"name": "s", "waiting": 1, "running": 0, "finished": 3}
    [line] = _idle_retries([row], "postgresql://u:hunter2@db.example:5432/acp")
    assert "hunter2" not in line
    assert "--storage postgresql://u:***@db.example:5432/acp --study s --n-trials 4;" in line
    assert "study drop --storage postgresql://u:***@db.example:5432/acp --study s --trial N" in line
    assert line.rstrip().endswith("(the URL's password shows as ***: put yours back)")
    [plain] = _idle_retries([row], "postgresql://u@db.example:5432/acp")
    assert plain.rstrip().endswith("--trial N") and "***" not in plain
    assert _idle_retries([{**row, "running": 1}], None) == []
