"""``acpstudy study ...`` and ``acpstudy worker``: flags -> StudySpec -> the service."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml

from ..checkpoints import CHECKPOINT_EVERY
from ..cli_args import Parser, add_pipeline_arguments, non_negative_int, pipeline_params, positive_int, quiet_optuna
from ..errors import ConfigError
from ..methods import METHODS
from ..objectives import MISS_VALUES
from ..storage import StorageOptions
from .definition import SWEEPS, merge_settings, read_config, study_name, study_spec
from .drop import idle_retries, register_drop
from .replay import register_replay

if TYPE_CHECKING:
    from .spec import StudySpec

__all__ = ["spec_from_args"]


def _assignments(items: list[str], flag: str) -> dict[str, str]:
    out = {}
    for text in items:
        if "=" not in text:
            raise ConfigError(f"{flag} expects NAME=VALUE, got {text!r}")
        name, value = text.split("=", 1)
        out[name.strip()] = value.strip()
    return out


def _named_options(items: list[str], flag: str) -> dict[str, Any] | None:
    """``NAME=VALUE`` options with YAML values (``4`` an int, ``true`` a bool); None when none given."""
    return {name: yaml.safe_load(value) for name, value in _assignments(items, flag).items()} or None


def _range(text: str, name: str) -> tuple[float, float]:
    try:
        low, high = (float(x) for x in text.split(":"))
    except ValueError:
        raise ConfigError(f"--range {name}: expected LOW:HIGH, got {text!r}") from None
    return low, high


def _settings(args: argparse.Namespace) -> dict[str, Any]:
    """The config file's settings (read once per command and kept on ``args``) with the flags laid
    over them."""
    cached = getattr(args, "_settings", None)
    if cached is not None:
        return dict(cached)
    flags = {
        "task": args.task,
        "method": args.method,
        "study": getattr(args, "study", None),
        "storage": getattr(args, "storage", None),
        "target": args.target,
        "r_max": args.r_max,
        "fix": {**pipeline_params(args), **_assignments(args.fix, "--fix")},
        "range": {name: _range(v, name) for name, v in _assignments(args.range, "--range").items()},
        "grid": {name: v.split(",") for name, v in _assignments(args.grid, "--grid").items()},
        "search": getattr(args, "search", None) or None,
        "seeds": args.seeds,
        "seed_base": args.seed_base,
        "sampler": args.sampler,
        "pruner": args.pruner,
        "sampler_options": _named_options(getattr(args, "sampler_option", []), "--sampler-option"),
        "pruner_options": _named_options(getattr(args, "pruner_option", []), "--pruner-option"),
        "default_trial": False if getattr(args, "no_default_trial", False) else None,
        "miss_value": getattr(args, "miss_value", None),
    }
    settings = merge_settings(read_config(getattr(args, "config", None)), flags)
    args._settings = settings
    return dict(settings)


def spec_from_args(args: argparse.Namespace) -> StudySpec:
    """A validated :class:`StudySpec` from ``study create/run/sweep`` flags and an optional config file."""
    values = args.values.split(",") if getattr(args, "values", None) else None
    return study_spec(_settings(args), over=getattr(args, "over", None), values=values)


def _default_name(args: argparse.Namespace) -> str:
    return study_name(_settings(args), over=getattr(args, "over", None))


def _storage(args: argparse.Namespace) -> str | None:
    storage = _settings(args).get("storage") if hasattr(args, "task") else args.storage
    return None if storage is None else str(storage)


def _options(args: argparse.Namespace) -> StorageOptions:
    return StorageOptions(heartbeat_interval=args.heartbeat_interval, grace_period=args.grace_period)


def _create(args: argparse.Namespace) -> tuple[Any, bool]:
    from .service import create_study

    spec = spec_from_args(args)
    return create_study(
        _default_name(args),
        spec,
        storage_url=_storage(args),
        artifacts=args.artifacts,
        cache_dir=args.cache_dir,
        build_expert=not args.defer_expert,
        expert_file=args.expert,
        demos_file=args.demos,
        progress=sys.stderr.isatty(),
        update=args.update,
    )


def _max_failures(args: argparse.Namespace) -> dict[str, Any]:
    """``--max-failures K`` for the service (absent: the service's default; 0: never stop)."""
    if args.max_failures is None:
        return {}
    return {"max_failures": args.max_failures or None}


def _checkpoints(args: argparse.Namespace) -> dict[str, Any]:
    """``--checkpoints DIR`` and ``--checkpoint-every SECONDS`` for the service (absent: its defaults)."""
    out: dict[str, Any] = {}
    if args.checkpoints is not None:
        out["checkpoints"] = args.checkpoints
    if args.checkpoint_every is not None:
        out["checkpoint_every"] = args.checkpoint_every
    return out


def _cmd_create(args: argparse.Namespace) -> int:
    study, created = _create(args)
    verb = "created" if created else "updated" if args.update else "exists, resumed"
    print(f"study {study.study_name} {verb} in {_storage(args) or 'sqlite:///acpstudy.db'}")
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from ..formatting import format_status
    from .spawn import run_workers
    from .status import study_status

    if args.task or args.config:
        study, _ = _create(args)
        name = study.study_name
    elif args.study:
        name = args.study
    else:
        raise ConfigError("give --study NAME to resume a study, or --task (and --method) to create one")
    try:
        codes = run_workers(
            name,
            _storage(args),
            n_workers=args.workers,
            n_trials=args.n_trials,
            cache_dir=args.cache_dir,
            artifacts=args.artifacts,
            options=_options(args),
            **_max_failures(args),
            **_checkpoints(args),
            linger=not args.no_linger,
        )
    except KeyboardInterrupt as exc:  # a user's stop (ctrl-C, SIGTERM): the workers re-enqueued their trials
        print(format_status(study_status(name, _storage(args))))
        print(f"acpstudy: stopped by {exc or 'SIGINT'}; the same command resumes the study", file=sys.stderr)
        return 130
    print(format_status(study_status(name, _storage(args))))
    if any(code != 0 for code in codes):
        print(f"acpstudy: error: workers exited with {codes}", file=sys.stderr)
        return 1
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    if args.sampler not in (None, "grid"):
        raise ConfigError(f"a sweep uses the grid sampler, not {args.sampler!r}")
    if args.create_only:
        return _cmd_create(args)
    return _cmd_run(args)


def _cmd_status(args: argparse.Namespace) -> int:
    from ..formatting import format_status
    from .status import study_status

    status = study_status(args.study, args.storage)
    print(json.dumps(status.to_dict(), indent=2, default=str) if args.json else format_status(status))
    return 0


def _cmd_list(args: argparse.Namespace) -> int:
    from ..formatting import format_table
    from .status import list_studies

    rows = list_studies(args.storage)
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        keys = ["trials", "finished", "running", "waiting", "failed"]
        print(
            format_table(
                ["study", "task", "method", "purpose", *keys],
                [[r["name"], r["task"], r["method"], r["purpose"], *(r[k] for k in keys)] for r in rows],
                align="llll" + "r" * len(keys),
            )
        )
        print("".join(idle_retries(rows, args.storage)), end="")
    return 0


def _cmd_enqueue(args: argparse.Namespace) -> int:
    from .enqueue import enqueue_from

    e = enqueue_from(args.study, args.source, args.storage, trial=args.trial, once=args.once)
    if e.earlier:
        print(f"study {e.study} took a trial of {args.source} before ({e.earlier}); nothing enqueued (--once)")
        return 0
    said = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in e.carried.items())
    rest = "".join(f"; {label}: {', '.join(names)}" for label, names in
                   (("its defaults for", e.defaults), ("clipped into its bounds", e.clipped)) if names)
    what = f"({said or 'no parameter of its space'}{rest})"
    print(f"study {e.study} already holds {e.source}'s point {what}; nothing enqueued" if e.duplicate
          else f"enqueued {e.source} in study {e.study} {what}")
    return 0


def _cmd_worker(args: argparse.Namespace) -> int:
    from .worker import run_worker

    quiet_optuna()
    report = run_worker(
        args.study,
        args.storage,
        n_trials=args.n_trials,
        cache_dir=args.cache_dir,
        artifacts=args.artifacts,
        options=_options(args),
        worker_index=args.worker_index,
        **_max_failures(args),
        **_checkpoints(args),
        linger=not args.no_linger,
    )
    return 130 if report.interrupted else 0


def _add_storage(p: argparse.ArgumentParser) -> None:
    p.add_argument("--storage", help="storage URL (default: sqlite:///acpstudy.db)")


def _add_worker_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--artifacts", help="artifact store: a folder or s3://bucket (default: beside the storage)")
    p.add_argument("--cache-dir", type=Path, help="expert cache (default: $ACPSTUDY_CACHE or ~/.cache/acpstudy)")
    p.add_argument(
        "--heartbeat-interval",
        type=positive_int,
        default=StorageOptions.heartbeat_interval,
        help="seconds between heartbeats (default: %(default)s)",
    )
    p.add_argument(
        "--grace-period",
        type=positive_int,
        default=StorageOptions.grace_period,
        help="seconds without heartbeat before a trial is failed and retried (default: %(default)s)",
    )
    p.add_argument(
        "--max-failures",
        type=non_negative_int,
        metavar="K",
        help="a worker stops with an error after K failed trials in a row (0: never; default: 3)",
    )
    p.add_argument("--checkpoints", metavar="DIR",
                   help="mid-seed checkpoints of fine-tuning, so that a stopped seed resumes where it was "
                        "(default: checkpoints/ in the study's artifact folder, or the cache for s3://)")
    p.add_argument("--checkpoint-every", type=non_negative_int, metavar="SECONDS",
                   help=f"seconds between checkpoints of a seed (0: none; default: {CHECKPOINT_EVERY})")
    p.add_argument("--no-linger", action="store_true", help="leave once the study's last trials all run elsewhere "
                   "(default: stay, to retry one whose worker dies)")


def _add_spec_arguments(p: argparse.ArgumentParser, *, required: bool) -> None:
    p.add_argument("--study", help="study name (default: <task>-<method>)")
    p.add_argument("--config", type=Path, help="YAML/JSON file with any of these settings (flags win)")
    add_pipeline_arguments(
        p,
        with_seed=False,
        task_required=required,
        method_default=None,
        methods=tuple(METHODS),
    )
    p.add_argument("--sampler", help="tpe (default), random, qmc, gp, cmaes or grid")
    p.add_argument("--pruner", help="none (default), median, halving or hyperband")
    p.add_argument("--sampler-option", action="append", default=[], metavar="NAME=VALUE",
                   help="an option of the Optuna sampler, e.g. n_startup_trials=4 for tpe (repeatable)")
    p.add_argument("--pruner-option", action="append", default=[], metavar="NAME=VALUE",
                   help="an option of the Optuna pruner, e.g. n_warmup_steps=5000 for median (repeatable)")
    p.add_argument(
        "--no-default-trial",
        action="store_true",
        help="do not start the search with the default configuration (zoo hyperparameters, Table I's n_exp)",
    )
    p.add_argument(
        "--miss-value",
        choices=MISS_VALUES,
        help="how a seed that misses G_tar counts: budget (n_exp + n_rol + budget, the default) or shortfall "
        "(plus budget * (G_tar - best return) / (G_tar - R_0), so a search where no seed reaches can rank them)",
    )
    p.add_argument("--seeds", type=positive_int, help="seeds per trial (default: 3, as in the paper)")
    p.add_argument("--seed-base", type=int, help="first seed (default: 0)")
    p.add_argument("--fix", action="append", default=[], metavar="NAME=VALUE", help="fix a parameter (repeatable)")
    p.add_argument("--range", action="append", default=[], metavar="NAME=LOW:HIGH", help="new bounds (repeatable)")
    p.add_argument(
        "--search",
        metavar="NAME,NAME,...",
        help="search only these dimensions, every other parameter at its default (zoo, Table I)",
    )
    p.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="NAME=V1,V2,...",
        help="grid values, for --sampler grid (repeatable)",
    )
    p.add_argument("--expert", type=Path, help="your own SB3 expert model for the whole study")
    p.add_argument("--demos", help="your own demonstrations for the whole study: an .npz file, or "
                   "minari:DATASET_ID from the local Minari data path")
    p.add_argument("--defer-expert", action="store_true", help="let the first worker build the expert")
    p.add_argument("--update", action="store_true",
                   help="an existing study takes the new sampler and pruner (its other settings cannot change)")
    _add_storage(p)
    _add_worker_options(p)


def register(sub: Any) -> None:
    study = sub.add_parser("study", help="create, run, inspect Optuna studies of the pipelines")
    ssub = study.add_subparsers(dest="study_command", required=True, parser_class=Parser)

    create = ssub.add_parser("create", help="create a study (or resume one of the same task, method, direction)")
    _add_spec_arguments(create, required=False)
    create.set_defaults(handler=_cmd_create)

    run = ssub.add_parser("run", help="create or resume a study and run N local worker processes")
    _add_spec_arguments(run, required=False)
    run.add_argument("--workers", type=positive_int, default=1, help="local worker processes (default: 1)")
    run.add_argument("--n-trials", type=positive_int, help="stop at this many finished trials in the study")
    run.set_defaults(handler=_cmd_run)

    sweep = ssub.add_parser("sweep", help="a grid study over n_rol (Fig. 3b) or n_exp (Fig. 3a), run by N workers")
    _add_spec_arguments(sweep, required=False)
    sweep.add_argument("--over", required=True, choices=tuple(SWEEPS),
                       help="the swept parameter (n_rol: ACP, n_tot over n_rol; n_exp: AP, return after BC)")
    sweep.add_argument("--values", help="comma-separated grid (default: n_rol 0,250,500,1000,2000,5000; "
                       "n_exp 100,...,10000)")
    sweep.add_argument("--workers", type=positive_int, default=1, help="local worker processes (default: 1)")
    sweep.add_argument("--n-trials", type=positive_int, help=argparse.SUPPRESS)
    sweep.add_argument("--create-only", action="store_true", help="create the study, run no worker")
    sweep.set_defaults(handler=_cmd_sweep)

    status = ssub.add_parser("status", help="trials by state, best so far, time per trial")
    status.add_argument("--study", required=True)
    _add_storage(status)
    status.add_argument("--json", action="store_true")
    status.set_defaults(handler=_cmd_status)

    lst = ssub.add_parser("list", help="the studies in a storage")
    _add_storage(lst)
    lst.add_argument("--json", action="store_true")
    lst.set_defaults(handler=_cmd_list)

    enq = ssub.add_parser("enqueue", help="run another study's trial (default: its best) as this study's next")
    enq.add_argument("--study", required=True, help="the study that runs it")
    enq.add_argument("--from", dest="source", required=True, help="the study it comes from (same task, any method)")
    enq.add_argument("--trial", type=int, help="the source's trial number (default: its best COMPLETE trial)")
    enq.add_argument("--once", action="store_true", help="nothing if the study took a trial of the source before")
    _add_storage(enq)
    enq.set_defaults(handler=_cmd_enqueue)
    register_drop(ssub)
    register_replay(ssub)

    worker = sub.add_parser("worker", help="one worker process: pull trials of a study until it has --n-trials")
    worker.add_argument("--study", required=True)
    _add_storage(worker)
    worker.add_argument("--n-trials", type=positive_int, help="stop at this many finished trials in the study")
    worker.add_argument("--worker-index", type=int, default=0, help="a label for logs and sampler seeds")
    _add_worker_options(worker)
    worker.set_defaults(handler=_cmd_worker)
