"""Give a one-trial study more (or fewer) seeds, keeping the seeds it finished (issue 15: NP's one-seed rule).

Where the paper's NP missed G_tar within 1e6 steps the default pass runs NP on one seed; where
ours then reaches, the rule no longer applies and the cell needs 3 seeds (Swimmer, Walker2d). A
study's seeds cannot change (its trials would mean different things), so this deletes the study
and creates it again with the new seeds: its one trial (the default configuration) becomes the
new study's waiting trial 0, carrying the finished seeds (``acpstudy.study.retry.carried_seeds``,
what a stopped trial's retry keeps), so that the next ``study run`` (``benchmarks/table1.sh``)
runs only the missing seeds. The objective reuses them only under the same pipeline configuration.

Fewer seeds (``--seeds 1``) is the same rule the other way: NP that started on 3 seeds because
the paper's NP reached, and then missed on seed 0 within its budget, may keep that one seed. The
study must wait with a retry that carries exactly the seeds kept, none of which reached G_tar
(the study is stopped while the next seed runs); that seed is dropped, its checkpoint left.

The study's FAIL trials (attempts of a stopped or dead worker, which the COMPLETE one retried) are
added back after the waiting trial, unchanged with their times, and the replaced trial's run time
is carried as ``elapsed_seconds``, so that ``benchmarks/study_cost.py`` still counts what they ran.
Everything is checked before the study is deleted; a study that is not of this shape (one COMPLETE
trial, or for fewer seeds one waiting retry, any others FAIL) is refused with a one-line error,
and nothing is changed.

    .venv/bin/python benchmarks/more_seeds.py --storage sqlite:///runs/table1.db --study Walker2d-v5-np --seeds 3
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from typing import Any

import optuna
from optuna.trial import FrozenTrial, TrialState

from acpstudy.objectives import RESUMED_ATTR
from acpstudy.study.names import SPEC_ATTR
from acpstudy.study.retry import carried_seeds
from acpstudy.study.service import create_study
from acpstudy.study.spec import StudySpec


def more_seeds(storage: str, name: str, n_seeds: int) -> str:
    """Recreate study ``name`` with seeds 0..n_seeds-1, its finished seeds carried; returns a summary."""
    try:
        study = optuna.load_study(study_name=name, storage=storage)
    except KeyError:
        raise SystemExit(f"more_seeds: no study {name!r} in {storage}") from None
    spec = StudySpec.from_dict(study.user_attrs[SPEC_ATTR])
    trials = study.get_trials(deepcopy=True)
    seeds = tuple(range(n_seeds))
    if n_seeds < len(spec.seeds):
        carried, failed = _fewer(name, spec, trials, seeds)
    else:
        carried, failed = _more(name, spec, trials, seeds)
    if not (spec.default_trial and spec.sampler != "grid" and spec.space.dimensions):
        raise SystemExit(f"more_seeds: study {name!r} does not start from its default configuration, "
                         "so a recreated study would have no trial 0 to carry the seeds")
    carried["from_study"] = f"{name} with seeds {list(spec.seeds)}, recreated with seeds {list(seeds)}"
    new_spec = dataclasses.replace(spec, seeds=seeds)  # validates before anything is deleted
    keep = {k: study.user_attrs[k] for k in study.user_attrs if k != SPEC_ATTR}
    optuna.delete_study(study_name=name, storage=storage)
    new, _ = create_study(name, new_spec, storage_url=storage, build_expert=False)
    for key, value in keep.items():  # the expert, the demonstrations, the artifact location, provenance
        if key not in new.user_attrs:
            new.set_user_attr(key, value)
    (waiting,) = new.get_trials(deepcopy=False, states=(TrialState.WAITING,))  # create_study's default trial
    # Optuna has no public call that sets a waiting trial's attribute
    new._storage.set_trial_user_attr(waiting._trial_id, RESUMED_ATTR, carried)
    for trial in failed:  # numbered after the waiting trial; their times and attributes as they were
        new.add_trial(trial)
    kept = f"; {len(failed)} failed attempt(s) kept" if failed else ""
    return (f"{name}: seeds {list(spec.seeds)} -> {list(seeds)}; trial 0 waits with "
            f"{len(carried['per_seed'])} finished seed(s) carried{kept}")


def _more(name: str, spec: StudySpec, trials: list[FrozenTrial], seeds: tuple[int, ...]) -> tuple[dict[str, Any],
                                                                                                   list[FrozenTrial]]:
    """More seeds: the study's one COMPLETE trial is carried (its run time with it)."""
    complete = [t for t in trials if t.state == TrialState.COMPLETE]
    failed = [t for t in trials if t.state == TrialState.FAIL]
    if len(complete) != 1 or len(complete) + len(failed) != len(trials):
        raise SystemExit(f"more_seeds: study {name!r} has {len(trials)} trial(s) "
                         f"({', '.join(t.state.name for t in trials)}), not one COMPLETE trial "
                         "and failed attempts")
    (old,) = complete
    if not set(spec.seeds) < set(seeds):
        raise SystemExit(f"more_seeds: seeds {list(seeds)} do not extend the study's {list(spec.seeds)}")
    carried = carried_seeds(old)
    if carried is None:
        raise SystemExit(f"more_seeds: trial {old.number} of {name!r} has no finished seeds to carry")
    if old.datetime_start is not None and old.datetime_complete is not None:  # its times go with it
        carried["elapsed_seconds"] = (old.datetime_complete - old.datetime_start).total_seconds()
    return carried, failed


def _fewer(name: str, spec: StudySpec, trials: list[FrozenTrial], seeds: tuple[int, ...]) -> tuple[dict[str, Any],
                                                                                                    list[FrozenTrial]]:
    """Fewer seeds, NP's one-seed rule (the issue allows one seed where NP does not reach G_tar
    within its budget): the study's waiting retry carries exactly the kept seeds, all missed; the
    seed in flight is dropped (its checkpoint is left for the user to remove)."""
    waiting = [t for t in trials if t.state == TrialState.WAITING]
    failed = [t for t in trials if t.state == TrialState.FAIL]
    if spec.method != "np":
        raise SystemExit(f"more_seeds: study {name!r} is {spec.method.upper()}; only NP may keep fewer seeds")
    if len(waiting) != 1 or len(waiting) + len(failed) != len(trials):
        raise SystemExit(f"more_seeds: study {name!r} has {len(trials)} trial(s) "
                         f"({', '.join(t.state.name for t in trials)}), not one waiting retry and failed attempts")
    carried = waiting[0].user_attrs.get(RESUMED_ATTR)
    if not isinstance(carried, dict):
        raise SystemExit(f"more_seeds: the waiting trial of {name!r} carries no finished seeds")
    done = [s.get("seed") for s in carried.get("per_seed", [])]
    if tuple(done) != seeds:
        raise SystemExit(f"more_seeds: the waiting trial of {name!r} carries seeds {done}, not {list(seeds)}")
    reached = [s["seed"] for s in carried["per_seed"] if s.get("reached")]
    if reached:
        raise SystemExit(f"more_seeds: seed(s) {reached} of {name!r} reached G_tar: NP's one-seed rule "
                         "is for a task NP does not reach")
    carried = dict(carried)
    carried["elapsed_seconds"] = 0.0  # the waiting trial never ran: its seeds' time is in the failed attempts
    return carried, failed


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--storage", required=True)
    parser.add_argument("--study", required=True)
    parser.add_argument("--seeds", type=int, default=3, help="the new seed count (seeds 0..N-1; default 3; fewer: "
                        "NP's one-seed rule, on a study whose waiting retry carries them, all missed)")
    args = parser.parse_args(argv)
    print(more_seeds(args.storage, args.study, args.seeds))
    return 0


if __name__ == "__main__":
    sys.exit(main())
