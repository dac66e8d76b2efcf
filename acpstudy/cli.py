"""``acpstudy`` command line: parses flags, calls the library, formats the answer.

Every deliberate error (:class:`~acpstudy.errors.AcpStudyError`) becomes one line on stderr and
exit status 2, and so does a storage that fails under a command (a file made read-only, a
server gone); a user's stop (ctrl-C, SIGTERM) exits 130; a traceback means a bug.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from .cli_args import (
    Parser,
    add_pipeline_arguments,
    cli_message,
    non_negative_int,
    pipeline_params,
    positive_int,
    setup_logging,
)
from .errors import AcpStudyError, ConfigError
from .methods import METHODS, NP
from .signals import sigterm_as_interrupt

__all__ = ["main"]

log = logging.getLogger("acpstudy")

Handler = Callable[[argparse.Namespace], int]


def _cmd_run(args: argparse.Namespace) -> int:
    from .demonstrations import load_demonstrations
    from .experts import load_expert
    from .formatting import EvaluationLines, format_result
    from .methods import get_method
    from .params import make_config
    from .pipelines import run_pipeline
    from .tasks import get_task

    task = get_task(args.task, target_return=args.target, r_max=args.r_max)
    if task.target_note and args.target is None:
        log.warning("%s: %s", task.env_id, cli_message(task.target_note))
    config = make_config(task, get_method(args.method).method, seed=args.seed, params=pipeline_params(args))
    expert = load_expert(args.expert, task) if args.expert else None
    demos = load_demonstrations(args.demos, task) if args.demos else None
    if args.method == NP and (expert or demos):
        raise ConfigError(f"--expert and --demos need a pretraining method, not {NP}")
    bars = not args.no_progress and sys.stderr.isatty()
    result = run_pipeline(
        config,
        cache_dir=args.cache_dir,
        expert=expert,
        demonstrations=demos,
        progress=bars,
        # without a terminal (a log file, CI, nohup) the bars are off: a line per evaluation instead
        reporter=None if bars or args.no_progress else EvaluationLines(config.task.target_return),
    )
    if args.json:
        print(result.to_json(indent=2))
    else:
        print(format_result(result))
    return 0


def _cmd_tasks(args: argparse.Namespace) -> int:
    from .formatting import format_table
    from .tasks import registry

    rows = [
        [t.env_id, t.time_limit, t.gamma, t.r_max, t.target_return, t.target_source, t.expert_algo, t.n_exp,
         "discrete" if t.discrete else "box"]
        for t in registry().values()
    ]
    if args.json:
        print(json.dumps([t.to_dict() for t in registry().values()], indent=2))
    else:
        print(
            format_table(
                ["task", "T", "gamma", "r_max", "G_tar", "G_tar source", "expert", "n_exp", "actions"],
                [[r[0], r[1], f"{r[2]:g}", f"{r[3]:g}", "-" if r[4] is None else f"{r[4]:g}", *r[5:]] for r in rows],
                align="lrrrrllrl",
            )
        )
    return 0


def _cmd_params(args: argparse.Namespace) -> int:
    from .formatting import format_table
    from .params import PARAMETERS

    print(
        format_table(
            ["name", "type", "meaning"], [[p.name, p.kind.__name__, p.help] for p in PARAMETERS.values()], align="lll"
        )
    )
    return 0


def _cmd_dashboard(args: argparse.Namespace) -> int:
    from .dashboards import serve_dashboard

    serve_dashboard(args.storage, host=args.host, port=args.port, artifacts=args.artifacts)
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from .reports import export
    from .reports.table import to_markdown

    report = export(
        args.storage,
        out_dir=args.out,
        formats=args.formats or ("latex", "markdown", "csv"),
        reeval=not args.no_reeval,
        reeval_seeds=range(1000, 1000 + args.reeval_seeds),
        workers=args.workers,
        cache_dir=args.cache_dir,
        dashboard=not args.no_dashboard,
        progress=sys.stderr.isatty(),
        tasks=args.tasks,
        reeval_methods=args.reeval_methods,
        paper_tasks=args.paper_tasks,
        checkpoints=args.checkpoints,
    )
    print(to_markdown(report.table), end="")
    for problem in report.problems:
        print(f"acpstudy: warning: {problem}", file=sys.stderr)
    print(f"wrote {len(report.files)} files to {args.out}/ and {report.dashboard_figures} figures into the studies "
          f"(see them: acpstudy dashboard --storage {args.storage or 'sqlite:///acpstudy.db'})")
    return 0


# -- entry point -----------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="acpstudy", description="Actor-critic pretraining for PPO: pipelines and Optuna studies.")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv: debug)")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)

    run = sub.add_parser("run", help="run one pipeline (NP, AP, PIRL or ACP) and print its step breakdown")
    add_pipeline_arguments(run)
    run.add_argument("--expert", type=Path, help="your own SB3 expert model (.zip) instead of the zoo-trained one")
    run.add_argument("--demos", help="your own demonstrations instead of an expert: an .npz file, or "
                     "minari:DATASET_ID from the local Minari data path")
    run.add_argument("--cache-dir", type=Path, help="expert cache (default: $ACPSTUDY_CACHE or ~/.cache/acpstudy)")
    run.add_argument("--json", action="store_true", help="print the full result as JSON")
    run.add_argument("--no-progress", action="store_true", help="no progress bars")
    run.set_defaults(handler=_cmd_run)

    tasks = sub.add_parser("tasks", help="list the task registry (T, gamma, r_max, G_tar and its source, expert)")
    tasks.add_argument("--json", action="store_true")
    tasks.set_defaults(handler=_cmd_tasks)

    params = sub.add_parser("params", help="list the pipeline parameters --set and studies accept")
    params.set_defaults(handler=_cmd_params)

    dash = sub.add_parser("dashboard", help="serve optuna-dashboard for a storage, artifacts attached")
    dash.add_argument("--storage", help="storage URL (default: sqlite:///acpstudy.db)")
    dash.add_argument("--host", default="127.0.0.1", help="bind address (default: 127.0.0.1; the dashboard has no "
                      "authentication)")
    dash.add_argument("--port", type=positive_int, default=8080, help="port (default: 8080)")
    dash.add_argument("--artifacts", help="artifact store (default: the one the studies recorded)")
    dash.set_defaults(handler=_cmd_dashboard)

    exp = sub.add_parser("export", help="Table I, ablations, sweeps and figures from the studies of a storage")
    exp.add_argument("--storage", help="storage URL (default: sqlite:///acpstudy.db)")
    exp.add_argument("--format", action="append", dest="formats", metavar="FORMAT",
                     help="latex, markdown or csv (repeatable; default: all three)")
    exp.add_argument("--out", type=Path, default=Path("acpstudy-report"), help="output folder (default: "
                     "acpstudy-report)")
    exp.add_argument("--reeval-seeds", type=positive_int, default=3,
                     help="fresh seeds of each best trial's re-evaluation (default: 3, seeds 1000, 1001, ...)")
    exp.add_argument("--no-reeval", action="store_true", help="use stored re-evaluations only, run none")
    exp.add_argument("--task", action="append", dest="tasks", metavar="TASK",
                     help="only this task's studies: re-evaluate and report just these (repeatable; default: all)")
    exp.add_argument("--reeval-method", action="append", dest="reeval_methods", metavar="METHOD",
                     choices=list(METHODS),
                     help="re-evaluate only this method's best trials (repeatable; default: all); the others "
                     "report their stored re-evaluations, or their search trials if they have none")
    exp.add_argument("--workers", type=positive_int, default=1, help="re-evaluations run at once (default: 1)")
    exp.add_argument("--cache-dir", type=Path, help="expert cache (default: $ACPSTUDY_CACHE or ~/.cache/acpstudy)")
    exp.add_argument("--checkpoints", metavar="DIR",
                     help="the re-evaluation workers' mid-seed checkpoints, so that a stopped seed resumes where it "
                     "was (default: checkpoints/ in the artifact folder each study recorded)")
    exp.add_argument("--paper-tasks", action="store_true",
                     help="a Table I row for each of the paper's 15 tasks (with --task, each of those among them), "
                     "in its order, even without studies")
    exp.add_argument("--no-dashboard", action="store_true", help="do not write the note and figures into the studies")
    exp.set_defaults(handler=_cmd_export)

    from .experts.cli import register as register_experts
    from .study.cli import register as register_study

    register_study(sub)
    register_experts(sub)
    _register_demos(sub)
    return parser


def _cmd_demos_export(args: argparse.Namespace) -> int:
    from .demonstrations import load_demonstrations
    from .tasks import get_task

    task = get_task(args.task)
    if args.demos:
        demos = load_demonstrations(args.demos, task)
    else:
        from .demonstrations import collect_demonstrations
        from .experts import ExpertConfig, get_expert
        from .pipelines import default_cache_dir
        from .seeding import stage_seed

        expert = get_expert(task, ExpertConfig(seed=args.expert_seed), cache_dir=args.cache_dir or default_cache_dir())
        demos = collect_demonstrations(expert, task, args.n_exp or task.n_exp, seed=stage_seed(args.seed,
                                                                                               "demonstrations"))
    from .minari_datasets import export_minari

    folder = export_minari(demos, args.dataset_id, task)
    print(f"wrote Minari dataset {args.dataset_id} ({len(demos):,} steps, {demos.n_episodes} episodes) to {folder}")
    return 0


def _register_demos(sub: Any) -> None:
    demos = sub.add_parser("demos", help="demonstrations in the community format (Minari)")
    dsub = demos.add_subparsers(dest="demos_command", required=True, parser_class=Parser)
    exp = dsub.add_parser("export", help="write demonstrations as a local Minari dataset")
    exp.add_argument("--task", required=True, help="the task the demonstrations are of")
    exp.add_argument("--dataset-id", required=True, help="Minari dataset id, e.g. acpstudy/hopper-expert-v0")
    exp.add_argument("--demos", help="demonstrations to export (.npz or minari:ID); default: collect them from "
                     "the task's expert")
    exp.add_argument("--n-exp", type=positive_int, help="expert steps to collect (default: the task's, Table I)")
    exp.add_argument("--seed", type=non_negative_int, default=0, help="run seed of the collection (default: 0)")
    exp.add_argument("--expert-seed", type=non_negative_int, default=0, help="seed of the expert (default: 0)")
    exp.add_argument("--cache-dir", type=Path, help="expert cache (default: $ACPSTUDY_CACHE or ~/.cache/acpstudy)")
    exp.set_defaults(handler=_cmd_demos_export)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, or a usage error already printed as one line
        return int(exc.code or 0) if not isinstance(exc.code, str) else 2
    setup_logging(args.verbose)
    from optuna.exceptions import StorageInternalError

    try:
        with sigterm_as_interrupt():
            return int(args.handler(args))
    except AcpStudyError as exc:
        print(f"acpstudy: error: {cli_message(str(exc))}", file=sys.stderr)
        return 2
    except StorageInternalError as exc:  # the storage failed under us: its own reason, one line
        from .storage import _first_line

        print(f"acpstudy: error: the storage failed: {_first_line(exc.__cause__ or exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("acpstudy: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
