"""What every ``acpstudy`` subcommand shares: argparse types and parser, the pipeline flags,
logging set-up and SIGTERM handling. ``acpstudy.cli`` and the subcommand modules
(``acpstudy.study.cli``, ``acpstudy.experts.cli``) import it; it imports none of them.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from collections.abc import Sequence
from typing import Any, NoReturn

from .methods import ACP, TABLE_METHODS

__all__ = [
    "Parser",
    "add_pipeline_arguments",
    "cli_message",
    "non_negative_int",
    "number",
    "pipeline_params",
    "positive_int",
    "positive_int_or_auto",
    "quiet_optuna",
    "setup_logging",
]


def _integer(text: str, minimum: int, requirement: str) -> int:
    """An integer flag: ``1e6`` and ``1_000_000`` are step counts too."""
    try:
        value = int(float(text)) if "e" in text.lower() else int(text.replace("_", ""))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < minimum:
        raise argparse.ArgumentTypeError(f"must be {requirement}, got {text!r}")
    return value


def positive_int(text: str) -> int:
    return _integer(text, 1, "a positive integer")


def non_negative_int(text: str) -> int:
    return _integer(text, 0, ">= 0")


def positive_int_or_auto(text: str) -> int | str:
    """A step count, or ``auto``: chosen by the pipeline (:mod:`acpstudy.autosize`)."""
    if text.strip().lower() == "auto":
        return "auto"
    try:
        float(text.replace("_", ""))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer or auto, got {text!r}") from None
    return _integer(text, 1, "a positive integer (or auto)")


def number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors and exit status 2, like the library's errors."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message}\n")


# -- run -------------------------------------------------------------------------------------


def add_pipeline_arguments(
    p: argparse.ArgumentParser,
    *,
    with_seed: bool = True,
    task_required: bool = True,
    methods: Sequence[str] = TABLE_METHODS,
    method_default: str | None = ACP,
) -> None:
    """Flags shared by ``run`` and ``study create``: task, method and pipeline settings."""
    p.add_argument("--task", required=task_required, help="Gymnasium task id, e.g. InvertedPendulum-v5")
    p.add_argument("--method", default=method_default, choices=list(methods),
                   help=f"{', '.join(methods)} (default: {method_default})")
    if with_seed:
        p.add_argument("--seed", type=non_negative_int, default=0, help="run seed (default: 0)")
    p.add_argument("--n-exp", type=positive_int_or_auto,
                   help="expert demonstration steps, or auto (default: the task's, Table I)")
    p.add_argument("--n-rol", type=positive_int_or_auto, help="ACP rollout steps, or auto (default: 1000)")
    p.add_argument("--budget", type=positive_int, help="fine-tuning steps at most (default: 1e6)")
    p.add_argument("--target", type=number, help="target return G_tar (default: the task's)")
    p.add_argument("--r-max", type=number, help="reward bound for the extended step limit (default: the task's)")
    p.add_argument("--tau", type=number, help="extended step limit tolerance (default: 0.1 r_max/(1-gamma))")
    p.add_argument("--eval-every", type=positive_int, help="training steps between evaluations (default: 1000)")
    p.add_argument("--eval-episodes", type=positive_int, help="episodes per evaluation (default: 30)")
    p.add_argument("--eval-screen", type=positive_int, metavar="K",
                   help="screened evaluations: the other episodes run only when the first K reach "
                        "eval.screen_at (default 0.8) of the way from the trivial return to G_tar (default: off)")
    p.add_argument("--eval-far-every", type=positive_int, metavar="N",
                   help="far evaluations: while an evaluation's mean is below eval.far_at (default 0.5) of the "
                        "way from the trivial return to G_tar, the next comes N steps later (default: off)")
    p.add_argument("--eval-confirm", type=positive_int, metavar="K",
                   help="confirmed crossings: an evaluation at or above G_tar counts only if its mean pooled "
                        "with K fresh batches of episodes stays there (default: off)")
    p.add_argument("--no-extended-step-limit", action="store_true", help="ACP ablation: roll out only to T")
    p.add_argument("--no-residual", action="store_true", help="ACP ablation: plain MLP actor, nothing frozen")
    p.add_argument("--expert-seed", type=non_negative_int, help="seed of the expert (default: 0)")
    p.add_argument("--expert-budget", type=positive_int, help="expert training steps at most (default: the zoo's)")
    p.add_argument(
        "--set",
        dest="params",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="any pipeline parameter, e.g. ppo.learning_rate=1e-4 (repeatable; `acpstudy params` lists them)",
    )


def pipeline_params(args: argparse.Namespace) -> dict[str, Any]:
    """The named parameters the shared flags set (flags first, ``--set`` overrides)."""
    from .params import parse_assignment

    params: dict[str, Any] = {}
    for flag, name in (
        ("n_exp", "n_exp"),
        ("n_rol", "n_rol"),
        ("budget", "budget"),
        ("tau", "tau"),
        ("eval_every", "eval.every"),
        ("eval_episodes", "eval.episodes"),
        ("eval_screen", "eval.screen"),
        ("eval_confirm", "eval.confirm"),
        ("eval_far_every", "eval.far_every"),
        ("expert_seed", "expert.seed"),
        ("expert_budget", "expert.budget"),
    ):
        value = getattr(args, flag, None)
        if value is not None:
            params[name] = value
    if getattr(args, "no_extended_step_limit", False):
        params["extended_step_limit"] = False
    if getattr(args, "no_residual", False):
        params["residual"] = False
    for text in args.params:
        name, value = parse_assignment(text)
        params[name] = value
    return params


#: Library errors name what to change as the Python API spells it (``update=True``); the CLI's
#: one-line error says it with the flag that sets it.
FLAGS = {
    "target_return=VALUE": "--target VALUE",
    "target_return must": "--target must",
    "r_max must": "--r-max must",
    "r_max=VALUE": "--r-max VALUE",
    "extended_step_limit=False": "--no-extended-step-limit",
    "update=True": "--update",
    "replace=True": "--replace",
    "bank=PATH": "--bank PATH",
    "only=": "--search ",
    "ranges=": "--range ",
    "another study name": "another --study name",
    "the settings name no task": "give --task (or task: in the config file)",
}


def cli_message(message: str) -> str:
    """A library error's message in the CLI's words (its flags instead of keyword arguments)."""
    for api, flag in FLAGS.items():
        message = message.replace(api, flag)
    return message


class _NoInterruptTraceback(logging.Filter):
    """Optuna logs a trial stopped by Ctrl-C/SIGTERM with its traceback; the reason is enough."""

    def filter(self, record: logging.LogRecord) -> bool:
        if record.exc_info and isinstance(record.exc_info[1], KeyboardInterrupt):
            record.exc_info, record.exc_text = None, None
        return True


def quiet_optuna() -> None:
    """For a worker process: Optuna's warnings only (the worker logs one line per trial itself),
    and a trial stopped by a signal without its traceback. The CLI's choice, not the library's."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    optimize_log = logging.getLogger("optuna.study._optimize")
    if not any(isinstance(f, _NoInterruptTraceback) for f in optimize_log.filters):
        optimize_log.addFilter(_NoInterruptTraceback())


def setup_logging(verbosity: int) -> None:
    """Log levels for ``-v`` counts, bare progress lines, and one torch thread per process."""
    level = logging.WARNING if verbosity == 0 else logging.INFO if verbosity == 1 else logging.DEBUG
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    # Progress lines (a trial finished, a study's counts) show at the default verbosity, bare.
    progress = logging.getLogger("acpstudy.progress")
    if not progress.handlers:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("%(message)s"))
        progress.addHandler(handler)
    progress.setLevel(logging.INFO)
    progress.propagate = False
    # One thread per worker process: on a 2-core machine two workers would otherwise fight. Set
    # without importing torch (2 s, 220 MB), which storage-only commands such as `study status`
    # never load: torch takes its intra-op thread count from OMP_NUM_THREADS when it starts, and
    # every training run sets its own count anyway (seeding.torch_threads).
    threads = os.environ.get("ACPSTUDY_TORCH_THREADS", "1")
    os.environ.setdefault("OMP_NUM_THREADS", threads)
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(int(threads))
