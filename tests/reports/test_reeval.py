"""Several processes re-evaluating one storage (table1.sh on both cores) start different studies."""

from __future__ import annotations

from pathlib import Path

import optuna

from acpstudy.reports.reeval import next_pending


def test_a_process_starts_first_the_re_evaluation_no_other_process_is_running(tmp_path: Path) -> None:
    """Both queues planned the same pending studies in the same order; without this the second one
    waited on the first one's trial, study after study, and the two cores re-evaluated as one."""
    url = f"sqlite:///{tmp_path / 's.db'}"
    running = optuna.create_study(study_name="t-acp.reeval-t4", storage=url)
    running.ask()  # another process's worker holds its one trial (RUNNING)
    optuna.create_study(study_name="t-ap.reeval-t0", storage=url)
    done = optuna.create_study(study_name="t-acp-search.reeval-t2", storage=url)
    done.tell(done.ask(), 1.0)

    assert next_pending(url, ["t-acp.reeval-t4", "t-ap.reeval-t0"]) == (1, True)  # the idle one first
    # only busy ones left: the first, whose worker waits on (or retries) the running trial
    assert next_pending(url, ["t-acp.reeval-t4"]) == (0, True)
    # finished elsewhere since it was planned: taken off the queue, nothing started
    assert next_pending(url, ["t-acp.reeval-t4", "t-acp-search.reeval-t2"]) == (1, False)
