"""The CLI in-process through ``main([...])``, and once through a real subprocess."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from acpstudy.cli import main
from acpstudy.data import Trajectories
from acpstudy.experts import Expert


def _error(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    rc = main(argv)
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    return err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (
            ["run", "--task", "InvertedPendulm-v5"],
            "unknown task 'InvertedPendulm-v5'; did you mean InvertedPendulum-v5",
        ),
        (["run", "--task", "InvertedPendulum-v5", "--n-exp", "0"], "--n-exp: must be a positive integer"),
        (["run", "--task", "InvertedPendulum-v5", "--n-rol", "-3"], "--n-rol: must be a positive integer"),
        (["run", "--task", "InvertedPendulum-v5", "--budget", "0"], "--budget: must be a positive integer"),
        (["run", "--task", "InvertedPendulum-v5", "--tau", "1001"], "tau must lie in (0, r_max/(1-gamma)] = (0, 1000]"),
        (["run", "--task", "InvertedPendulum-v5", "--tau", "0"], "tau must lie in"),
        (["run", "--task", "InvertedPendulum-v5", "--set", "ppo.gamma=2"], "ppo.gamma must lie in (0.0, 1.0]"),
        (
            ["run", "--task", "InvertedPendulum-v5", "--set", "bc.epoch=3"],
            "unknown parameter 'bc.epoch'; did you mean bc.epochs",
        ),
        (["run", "--task", "Pendulum-v1"], "is not in acpstudy's registry: give its target return"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(capsys: pytest.CaptureFixture[str], argv: list[str], message: str) -> None:
    assert message in _error(capsys, argv)


def test_an_expert_file_of_another_task(capsys: pytest.CaptureFixture[str], ip_expert: Expert) -> None:
    err = _error(capsys, ["run", "--task", "InvertedDoublePendulum-v5", "--expert", str(ip_expert.model_path)])
    assert "trained on InvertedPendulum-v5, not InvertedDoublePendulum-v5" in err


def test_demonstrations_that_do_not_fit_the_task(
    capsys: pytest.CaptureFixture[str], ip_demos: Trajectories, tmp_path: Path
) -> None:
    wrong = tmp_path / "wrong.npz"
    np.savez(
        wrong,
        observations=ip_demos.observations[:, :3],
        actions=ip_demos.actions,
        rewards=ip_demos.rewards,
        terminated=ip_demos.terminated,
        truncated=ip_demos.truncated,
    )
    err = _error(capsys, ["run", "--task", "InvertedPendulum-v5", "--method", "ap", "--demos", str(wrong)])
    assert "observations of size 3" in err and "needs 4" in err
    other = tmp_path / "other.npz"
    ip_demos.save(other)
    err = _error(capsys, ["run", "--task", "Hopper-v5", "--method", "ap", "--demos", str(other)])
    assert "recorded on InvertedPendulum-v5, not Hopper-v5" in err
    err = _error(capsys, ["run", "--task", "InvertedPendulum-v5", "--method", "np", "--demos", str(other)])
    assert "need a pretraining method" in err


# With the in-window expert (637 of G_tar 950) NP and ACP reach G_tar on seed 0; AP's BC policy
# (624) collapses to about 50 within 2k PPO steps and stays there through 30k (catastrophic
# forgetting, issue 12), so only the step accounting is asserted for AP and PIRL.
REACHES_ON_SEED_0 = {"np", "acp"}


@pytest.mark.slow
@pytest.mark.parametrize("method", ["np", "ap", "pirl", "acp"])
def test_each_method_runs_and_accounts_its_steps_on_inverted_pendulum(
    capsys: pytest.CaptureFixture[str], cache_dir: Path, method: str
) -> None:
    budget = "15000" if method in REACHES_ON_SEED_0 else "4000"
    argv = ["run", "--task", "InvertedPendulum-v5", "--method", method, "--seed", "0", "--n-exp", "1000",
            "--budget", budget, "--cache-dir", str(cache_dir)]
    assert main([*argv, "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    if method in REACHES_ON_SEED_0:
        assert r["reached"] and r["final_return"] >= 950
    assert r["n_tot"] == r["n_exp"] + r["n_rol"] + r["n_fro"] + r["n_fine"]
    assert r["n_fine"] == r["curve"]["steps"][-1] - r["n_fro"] or not r["reached"]
    if method == "pirl":
        assert r["n_fro"] > 0
    # the same run prints the step breakdown as a table (same seed, same numbers)
    assert main(argv) == 0
    out = capsys.readouterr().out
    status = "reached" if r["reached"] else "did NOT reach"
    assert f"{method.upper()} on InvertedPendulum-v5, seed 0: {status} G_tar = 950" in out
    for name in ("n_exp", "n_rol", "n_fro", "n_fine"):
        assert f"{r[name]:,}" in next(line for line in out.splitlines() if line.startswith(name))
    assert f"{r['n_tot']:,}" in next(line for line in out.splitlines() if line.startswith("n_tot"))


@pytest.mark.slow
@pytest.mark.integration
def test_the_console_script_runs_in_a_real_process(cache_dir: Path) -> None:
    exe = Path(sys.executable).with_name("acpstudy")
    proc = subprocess.run(
        [
            str(exe),
            "run",
            "--task",
            "InvertedPendulum-v5",
            "--method",
            "acp",  # reaches on seed 0 with the in-window expert (AP does not: see REACHES_ON_SEED_0)
            "--n-exp",
            "1000",
            "--budget",
            "15000",
            "--json",
            "--cache-dir",
            str(cache_dir),
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    r = json.loads(proc.stdout)
    assert r["reached"] and r["n_tot"] == r["n_exp"] + r["n_rol"] + r["n_fro"] + r["n_fine"]
    proc = subprocess.run([str(exe), "run", "--task", "Nope-v0"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and proc.stderr.startswith("acpstudy: error: unknown task 'Nope-v0'")


@pytest.mark.slow  # a real run in a subprocess (about 6 s here)
def test_a_run_without_a_terminal_prints_progress_lines(cache_dir: Path) -> None:
    """No terminal (a log file, CI): the progress bars are off; a line per evaluation instead of
    nothing until the end."""
    proc = subprocess.run(
        [sys.executable, "-m", "acpstudy", "run", "--task", "InvertedPendulum-v5", "--method", "np", "--budget",
         "512", "--eval-every", "256", "--eval-episodes", "5", "--target", "1e9", "--cache-dir", str(cache_dir)],
        capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.startswith("fine-tune: 0 steps, return "), proc.stderr
    assert "(G_tar 1e+09)" in proc.stderr
