"""Creating, resuming and inspecting studies; bad input writes nothing."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import optuna
import pytest

from acpstudy.cli import main
from acpstudy.errors import ConfigError
from acpstudy.study import SPEC_ATTR, StudySpec, create_study, run_worker, study_status
from acpstudy.study.service import EXPERT_ATTR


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


def test_another_task_method_or_direction_is_refused(tmp_path: Path, quick_spec, cache_dir: Path) -> None:
    url = f"sqlite:///{tmp_path / 's.db'}"
    create_study("s", quick_spec(), storage_url=url, cache_dir=cache_dir)
    before = (tmp_path / "s.db").read_bytes()
    with pytest.raises(ConfigError, match="exists for task InvertedPendulum-v5, method ap"):
        create_study("s", quick_spec(method="np"), storage_url=url, cache_dir=cache_dir)
    optuna.create_study(study_name="max", storage=url, direction="maximize")
    with pytest.raises(ConfigError, match="exists with direction maximize, not minimize"):
        create_study("max", quick_spec(), storage_url=url, cache_dir=cache_dir)
    assert StudySpec.from_dict(optuna.load_study(study_name="s", storage=url).user_attrs[SPEC_ATTR]).method == "ap"
    del before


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
    from acpstudy.objectives import METHOD_VARIANTS, Objective, search_space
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
    base, switches = METHOD_VARIANTS[method]
    default = make_config(task, base, params={"budget": spec.budget, **switches}).to_dict()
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
