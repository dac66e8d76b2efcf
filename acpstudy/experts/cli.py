"""``acpstudy experts``: the bank of shipped experts, and training one into it."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

__all__ = ["register"]


def _config(args: argparse.Namespace) -> Any:
    from .record import ExpertConfig

    return ExpertConfig(algo=args.algo, backend=args.backend, seed=args.seed, fraction=args.fraction,
                        window=args.window, budget=args.budget)


def _cmd_list(args: argparse.Namespace) -> int:
    from ..formatting import format_table
    from .bank import bank_entries

    rows = bank_entries(args.bank, _config(args))
    if args.json:
        print(json.dumps([r.to_dict() for r in rows], indent=2))
        return 0

    def num(x: Any, fmt: str = "{:,.4g}") -> str:
        return "-" if x is None else fmt.format(x)

    table = []
    for r in rows:
        d = r.to_dict()
        ret = "-" if d["return"] is None else f"{d['return']:.4g} ± {d['return_std']:.3g} ({d['episodes']})"
        status = r.status
        if r.status == "training":
            buffer = {"whole": "", "tail": ", buffer tail", "none": ", no buffer", None: ""}[r.snapshot_buffer]
            status = f"training (snapshot at {r.snapshot_steps:,}{buffer})"
        if r.status == "shipped" and not r.fingerprint_matches:
            status += " (other recipe)"
        rc = d["recheck"]
        recheck = "-" if not rc else f"{rc['normalised']:.3f} ± {rc['normalised_se']:.3f} ({rc['episodes']})"
        table.append([r.task, r.algo, r.backend or "-", num(d["training_steps"], "{:,}"),
                      num(d["wall_seconds"] and d["wall_seconds"] / 60, "{:.1f}"), ret, num(d["expert_target"]),
                      num(d["target"]), num(d["normalised"], "{:.3f}"),
                      "-" if d["in_window"] is None else ("yes" if d["in_window"] else "no"),
                      recheck, (d["sha256"] or "-")[:12], status])
    print(format_table(["task", "algo", "backend", "steps", "min", "return ± std (episodes)", "c·G_tar", "G_tar",
                        "normalised", "in window", "recheck ± SE", "sha256", "status"], table,
                       align="lllrrrrrrlrll"))
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    from .bank import train_into_bank

    for task in args.tasks:
        info = train_into_bank(task, _config(args), bank=args.bank, replace=args.replace, progress=True,
                               target_return=args.target, r_max=args.r_max)
        print(f"{task}: {info.algo} expert, return {info.achieved_return:.4g} ± {info.achieved_std:.3g} over "
              f"{info.final_episodes} episodes (normalised {info.normalised:.3f}), {info.training_steps:,} steps")
    return 0


def _cmd_recheck(args: argparse.Namespace) -> int:
    import sys

    from .bank import default_bank
    from .recheck import recheck_expert

    def progress(done: int, mean: float) -> None:
        print(f"\r{task}: {done}/{args.episodes} episodes, mean {mean:.4g}", end="", file=sys.stderr, flush=True)

    for task in args.tasks:
        rc = recheck_expert(task, args.bank or default_bank(), episodes=args.episodes, batch=args.batch,
                            progress=progress)
        print(file=sys.stderr)
        lo, hi = rc["normalised_95"]
        print(f"{task}: {rc['return']:.5g} ± {rc['se']:.3g} (SE) over {rc['episodes']} fresh episodes, normalised "
              f"{rc['normalised']:.3f} (95%: {lo:.3f} to {hi:.3f}), in window: {'yes' if rc['in_window'] else 'no'}")
    return 0


def _cmd_pack(args: argparse.Namespace) -> int:
    from .bank import default_bank
    from .snapshots import write_buffer_tail

    for task in args.tasks:
        out = write_buffer_tail((args.bank or default_bank()) / ".snapshots" / task, args.transitions)
        print(f"{task}: the newest {out.transitions:,} of {out.of:,} transitions, "
              f"{out.bytes / 2**20:.1f} MB (buffer.npz: {out.buffer_bytes / 2**20:.1f} MB), in buffer-tail.npz")
    return 0


def register(sub: Any) -> None:
    from ..cli_args import non_negative_int, number, positive_int

    def common(p: argparse.ArgumentParser) -> None:
        p.add_argument("--bank", type=Path, help="the bank folder (default: $ACPSTUDY_EXPERT_BANK or the "
                       "repository's benchmarks/experts)")
        p.add_argument("--algo", choices=["ppo", "sac", "td3", "tqc"], help="expert algorithm (default: the task's)")
        p.add_argument("--backend", choices=["sb3", "sbx"], help="sb3 or sbx (default: sbx for off-policy)")
        p.add_argument("--seed", type=non_negative_int, default=0, help="expert seed (default: 0)")
        p.add_argument("--fraction", type=number, default=0.65, help="c, the window's lower edge (default: 0.65)")
        p.add_argument("--window", type=number, default=0.1, help="w, the window's width (default: 0.1)")
        p.add_argument("--budget", type=positive_int, help="training steps at most (default: the zoo's)")

    experts = sub.add_parser("experts", help="the shipped expert bank: algorithm, return, window, file hash")
    common(experts)
    experts.add_argument("--json", action="store_true")
    experts.set_defaults(handler=_cmd_list)
    esub = experts.add_subparsers(dest="experts_command")
    train = esub.add_parser("train", help="train (or resume) experts into the bank")
    train.add_argument("--task", dest="tasks", action="append", required=True, metavar="TASK", help="repeatable")
    train.add_argument("--replace", action="store_true", help="replace a bank expert of another recipe")
    train.add_argument("--target", type=number, help="G_tar of a task outside the registry (a Gymnasium id or "
                       "module:EnvId), as its studies will give it")
    train.add_argument("--r-max", type=number, help="its reward bound (ACP's extended step limit)")
    common(train)
    train.set_defaults(handler=_cmd_train)
    recheck = esub.add_parser("recheck", help="score shipped experts on fresh episodes, into their records")
    recheck.add_argument("--task", dest="tasks", action="append", required=True, metavar="TASK", help="repeatable")
    recheck.add_argument("--episodes", type=positive_int, default=400, help="fresh episodes (default: 400)")
    recheck.add_argument("--batch", type=positive_int, default=50, help="episodes side by side (default: 50)")
    recheck.add_argument("--bank", type=Path, help="the bank folder (default: $ACPSTUDY_EXPERT_BANK or the "
                         "repository's benchmarks/experts)")
    recheck.set_defaults(handler=_cmd_recheck)
    pack = esub.add_parser("pack", help="the newest transitions of a stopped training's replay buffer, small enough "
                           "to commit (buffer-tail.npz; a resume without buffer.npz loads it)")
    pack.add_argument("--task", dest="tasks", action="append", required=True, metavar="TASK", help="repeatable")
    pack.add_argument("--transitions", type=positive_int, default=100_000, help="transitions kept (default: 100,000)")
    pack.add_argument("--bank", type=Path, help="the bank folder (default: $ACPSTUDY_EXPERT_BANK or the "
                      "repository's benchmarks/experts)")
    pack.set_defaults(handler=_cmd_pack)
