"""Several processes re-evaluating one storage (table1.sh on both cores) start different studies."""

from __future__ import annotations

from pathlib import Path

import optuna

from acpstudy.reports.reeval import CLAIM_SECONDS, claim, next_pending


def test_a_process_starts_first_the_re_evaluation_no_other_process_started(tmp_path: Path) -> None:
    """Both queues planned the same pending studies in the same order. Without this the second one
    waited on the first one's trial, study after study, and the two cores re-evaluated as one; and
    where both workers asked at once (a worker takes seconds to start), a study got two trials."""
    url = f"sqlite:///{tmp_path / 's.db'}"
    running = optuna.create_study(study_name="t-acp.reeval-t4", storage=url)
    running.ask()  # another process's worker holds its one trial (RUNNING)
    optuna.create_study(study_name="t-ap.reeval-t0", storage=url)
    done = optuna.create_study(study_name="t-acp-search.reeval-t2", storage=url)
    done.tell(done.ask(), 1.0)
    optuna.create_study(study_name="t-ap-search.reeval-t1", storage=url)

    assert next_pending(url, ["t-acp.reeval-t4", "t-ap.reeval-t0"]) == (1, "start")  # the idle one first
    # only running ones left: the first, whose worker waits on (or retries) the running trial
    assert next_pending(url, ["t-acp.reeval-t4"]) == (0, "start")
    # finished elsewhere since it was planned: taken off the queue, nothing started
    assert next_pending(url, ["t-acp.reeval-t4", "t-acp-search.reeval-t2"]) == (1, "done")
    # claimed by another process whose worker has not asked yet: not started twice
    assert claim(url, "t-ap-search.reeval-t1", settle=0.0)
    assert next_pending(url, ["t-ap-search.reeval-t1", "t-ap.reeval-t0"]) == (1, "start")
    assert next_pending(url, ["t-ap-search.reeval-t1"]) == (-1, "wait")
    assert next_pending(url, ["t-ap-search.reeval-t1", "t-acp.reeval-t4"]) == (1, "start")
    # a claim whose worker never asked (its process died) runs out
    later = optuna.load_study(study_name="t-ap-search.reeval-t1", storage=url).user_attrs[
        "acpstudy.reeval_claim"]["at"] + CLAIM_SECONDS + 1
    assert next_pending(url, ["t-ap-search.reeval-t1"], now=later) == (0, "start")


def test_of_two_processes_claiming_a_study_in_the_same_second_one_starts_it(tmp_path: Path) -> None:
    """Both read it unclaimed and both claim it: each reads its claim back after the other wrote,
    and only the last writer keeps it (before, the other's worker waited on it for two minutes)."""
    import threading
    from unittest import mock

    from acpstudy.reports import reeval

    url = f"sqlite:///{tmp_path / 's.db'}"
    optuna.create_study(study_name="t-acp.reeval-t0", storage=url)
    started: dict[str, bool] = {}

    def process() -> None:  # a process of its own: its host name is the thread's name
        started[threading.current_thread().name] = claim(url, "t-acp.reeval-t0", settle=0.5)

    with mock.patch.object(reeval.socket, "gethostname", side_effect=lambda: threading.current_thread().name):
        threads = [threading.Thread(target=process, name=name) for name in ("a", "b")]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    assert sorted(started.values()) == [False, True]  # exactly one starts it
    kept = optuna.load_study(study_name="t-acp.reeval-t0", storage=url).user_attrs["acpstudy.reeval_claim"]
    assert started[kept["by"].split(":")[0]] is True


def _searched(url: str, name: str, tmp_path: Path, **spec: object) -> optuna.Study:
    """A tuning study of AP on InvertedPendulum with one finished trial (no pipeline run)."""
    from acpstudy.objectives import search_space
    from acpstudy.study import StudySpec, create_study
    from acpstudy.tasks import get_task

    task = get_task("InvertedPendulum-v5")
    space = search_space("ap", task, fixed={}, grid={"ppo.learning_rate": [3e-4, 1e-3]}, groups=())
    study, _ = create_study(name, StudySpec(task=task.env_id, method="ap", space=space, seeds=(0,), budget=8192,
                                            sampler="grid", **spec),  # type: ignore[arg-type]
                            storage_url=url, artifacts=str(tmp_path / "elsewhere"), build_expert=False)
    trial = study.ask()
    trial.suggest_categorical("ppo.learning_rate", [3e-4, 1e-3])
    trial.set_user_attr("params", {"ppo.learning_rate": 3e-4})
    study.tell(trial, 5000.0)
    return study


def test_the_re_evaluation_workers_checkpoint_where_they_are_told(tmp_path: Path) -> None:
    """``export --checkpoints DIR`` reaches each worker's command line; without it the worker
    checkpoints into the artifact folder the study recorded, which on a storage made on another
    machine is that machine's path (Reacher's AP seed 1002 restarted from step 0 there)."""
    from unittest import mock

    from acpstudy.reports import reeval

    url = f"sqlite:///{tmp_path / 's.db'}"
    _searched(url, "ip-ap", tmp_path)
    commands: list[list[str]] = []

    def worker(cmd: list[str], **_: object) -> mock.Mock:
        commands.append(cmd)
        finished = optuna.load_study(study_name=cmd[cmd.index("--study") + 1], storage=url)
        finished.tell(finished.ask(), 4000.0)  # the worker's trial, done
        return mock.Mock(poll=mock.Mock(return_value=0), returncode=0)

    with mock.patch.object(reeval.subprocess, "Popen", side_effect=worker), \
            mock.patch.object(reeval, "claim", return_value=True):
        assert reeval.reevaluate(url, seeds=(1000,), progress=False, checkpoints=str(tmp_path / "ck")) == []
        (cmd,) = commands
        assert cmd[cmd.index("--study") + 1] == "ip-ap.reeval-t0"
        assert cmd[cmd.index("--checkpoints") + 1] == str(tmp_path / "ck")
        optuna.delete_study(study_name="ip-ap.reeval-t0", storage=url)
        commands.clear()
        assert reeval.reevaluate(url, seeds=(1000,), progress=False) == []
        assert "--checkpoints" not in commands[0]  # the worker's default: the study's artifact folder


def test_only_studies_the_tables_report_are_re_evaluated(tmp_path: Path) -> None:
    """A study at a G_tar its task has since left, or one marked superseded, is left out of the
    tables; re-evaluating it spent a worker on nothing (Pusher's study at its old target -28.6
    was planned, and its worker failed for an expert no longer shipped)."""
    from acpstudy.reports.reeval import plan_reevaluations
    from acpstudy.study.names import SUPERSEDED_ATTR

    url = f"sqlite:///{tmp_path / 's.db'}"
    _searched(url, "ip-ap", tmp_path)
    _searched(url, "ip-ap-old-target", tmp_path, target=500.0)
    _searched(url, "ip-ap-superseded", tmp_path).set_user_attr(SUPERSEDED_ATTR, "a bug in its evaluation")
    assert plan_reevaluations(url, (1000,)) == ["ip-ap.reeval-t0"]
    assert "ip-ap-old-target.reeval-t0" not in optuna.get_all_study_names(url)
