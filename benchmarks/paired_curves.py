"""How much two studies' learning curves move together, seed by seed (issue 15, item 5).

Every method's evaluations of one seed draw the same initial states at the same evaluation
(``VectorEvaluator`` seeds from the run seed and the call's index), so two methods whose
policies are alike score alike wherever an evaluation's 30 episodes are easy or hard. This
reads the best complete trial of two studies (else the seeds so far of the latest trial) and
prints, per seed, where each first reached
G_tar and the correlation of their evaluations with each curve's trend removed (a centred moving
average over ``--window`` evaluations): near 1, the evaluation's initial states, not the method,
decide each step of the curves, and the first step at G_tar with them. ``--shift 1`` pairs each
seed of A with the next seed of B, whose evaluations drew other initial states: the control.

    .venv/bin/python benchmarks/paired_curves.py --storage sqlite:///benchmarks/results/reproduction/studies.db \\
        Reacher-v5-ap Reacher-v5-acp
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import optuna


def _curves(storage: str, name: str) -> tuple[dict[int, dict[str, list[float]]], float, str]:
    """The best complete trial's curves, else (a trial in flight) the latest trial's seeds so far."""
    study = optuna.load_study(study_name=name, storage=storage)
    with_curves = [t for t in study.trials if t.user_attrs.get("curves")]
    done = [t for t in with_curves if t.state == optuna.trial.TrialState.COMPLETE]
    if done:
        trial = min(done, key=lambda t: float("inf") if t.value is None else t.value)
    elif with_curves:
        trial = with_curves[-1]
    else:
        raise SystemExit(f"study {name!r} has no trial with curves")
    target = float(trial.user_attrs["config"]["task"]["target_return"])  # the target the trial ran to
    return {int(c["seed"]): c for c in trial.user_attrs["curves"]}, target, f"trial {trial.number} ({trial.state.name})"



def _detrended(y: np.ndarray, window: int) -> np.ndarray:
    pad = window // 2
    padded = np.pad(y, pad, mode="edge")
    return y - np.convolve(padded, np.ones(window) / window, mode="valid")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--storage", required=True)
    p.add_argument("--window", type=int, default=9, help="evaluations in the moving average (odd)")
    p.add_argument("--target", type=float, default=None, help="G_tar (default: the trials' own)")
    p.add_argument("--shift", type=int, default=0,
                   help="pair seed i of A with the i+shift-th seed of B (a control: other initial states)")
    p.add_argument("a")
    p.add_argument("b")
    args = p.parse_args()
    if args.window < 3 or args.window % 2 == 0:
        raise SystemExit(f"--window must be odd and at least 3, got {args.window}")
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    (ca, ta, trial_a), (cb, _, trial_b) = _curves(args.storage, args.a), _curves(args.storage, args.b)
    target = args.target if args.target is not None else ta
    rows = []
    seeds = sorted(set(ca) & set(cb))
    for i, seed in enumerate(seeds):
        a, b = ca[seed], cb[seeds[(i + args.shift) % len(seeds)]]
        steps = sorted(set(a["steps"][1:]) & set(b["steps"][1:]))  # after step 0: the evaluations both made
        ya = np.array([a["mean"][a["steps"].index(s)] for s in steps])
        yb = np.array([b["mean"][b["steps"].index(s)] for s in steps])

        def first(c: dict[str, list[float]]) -> int | None:
            return next((int(s) for s, m in zip(c["steps"], c["mean"]) if m >= target), None)

        corr = float(np.corrcoef(_detrended(ya, args.window), _detrended(yb, args.window))[0, 1]) \
            if len(steps) > args.window else float("nan")
        raw = float(np.corrcoef(ya, yb)[0, 1])
        rows.append({"seed": seed, "evaluations": len(steps), "first_at_target": [first(a), first(b)],
                     "detrended_correlation": round(corr, 3), "raw_correlation": round(raw, 3)})
    print(json.dumps({"a": f"{args.a} {trial_a}", "b": f"{args.b} {trial_b}", "target": target,
                      "window": args.window, "shift": args.shift, "seeds": rows}, indent=1))


if __name__ == "__main__":
    main()
