"""benchmarks/queue.sh, the reproduction's queue: entries in order, each one's settings its own.

table1.sh is replaced by a stand-in that prints what it was given (a tree of its own, TREE), so
the test sees what the real script would receive and nothing touches the checkout's storage.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

QUEUE = Path(__file__).resolve().parents[1] / "benchmarks" / "queue.sh"
SHOWN = ("TASKS", "METHODS", "SEARCH", "EVAL_SCREEN_Z", "EVAL_SCREEN", "COMMITTED", "WORK", "PYTHONPATH")


def _tree(tmp_path: Path, rc: int = 0) -> Path:
    tree = tmp_path / "tree"
    (tree / "benchmarks").mkdir(parents=True)
    stub = tree / "benchmarks" / "table1.sh"
    lines = [f'echo "{name}=${{{name}-unset}}"' for name in SHOWN]
    lines.append('echo "CPUS=$(taskset -pc $$ | cut -d: -f2 | tr -d " ")"')
    stub.write_text("#!/usr/bin/env bash\n" + "\n".join(lines) + f"\nexit {rc}\n")
    stub.chmod(0o755)
    return tree


def _run(tmp_path: Path, *args: str, rc: int = 0) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "TREE": str(_tree(tmp_path, rc)), "WORK": str(tmp_path / "work.db"),
           "CHECKPOINTS": str(tmp_path / "checkpoints"), "BIN": "/nonexistent"}
    env.pop("EVAL_SCREEN_Z", None)
    return subprocess.run(["bash", str(QUEUE), *args], env=env, capture_output=True, text=True, timeout=60)


def _runs(stdout: str) -> list[dict[str, str]]:
    runs: list[dict[str, str]] = []
    for line in stdout.splitlines():
        if line.startswith("### start"):
            runs.append({})
        elif "=" in line and runs and not line.startswith("###"):
            name, value = line.split("=", 1)
            runs[-1][name] = value
    return runs


NO_TASKSET = shutil.which("taskset") is None or 0 not in os.sched_getaffinity(0)
NEEDS_CPU0 = pytest.mark.skipif(NO_TASKSET, reason="needs taskset (util-linux) and CPU 0 in this process's affinity")


@NEEDS_CPU0
def test_each_entry_runs_table1_with_its_own_settings_on_the_given_cores(tmp_path: Path) -> None:
    proc = _run(tmp_path, "0", "c0.db", "Walker2d-v5:acp:SEARCH=1,EVAL_SCREEN_Z=3", "Pusher-v5:acp ap pirl",
                "Reacher-v5:acp:EVAL_SCREEN=")
    assert proc.returncode == 0, proc.stderr
    first, second, third = _runs(proc.stdout)
    assert (first["TASKS"], first["METHODS"]) == ("Walker2d-v5", "acp")
    assert (first["SEARCH"], first["EVAL_SCREEN_Z"]) == ("1", "3")
    # the next entry does not inherit the first one's settings; METHODS may hold spaces
    assert (second["METHODS"], second["SEARCH"], second["EVAL_SCREEN_Z"]) == ("acp ap pirl", "unset", "unset")
    assert second["EVAL_SCREEN"] == "5" and third["EVAL_SCREEN"] == ""  # the default, and an entry turning it off
    assert first["CPUS"] == "0"
    # paths are absolute (table1.sh runs in the tree), the tree is on the import path
    assert first["COMMITTED"] == str(Path.cwd() / "c0.db") and first["PYTHONPATH"] == str(tmp_path / "tree")
    assert first["WORK"] == str(tmp_path / "work.db")
    # a COMMITTED in a folder that does not exist yet is made there, not at the root
    again = tmp_path / "again"
    other = _run(again, "0", str(again / "new" / "c.db"), "Reacher-v5:acp")
    assert _runs(other.stdout)[0]["COMMITTED"] == str(again / "new" / "c.db")
    assert proc.stdout.count("### done") == 3 and "rc=0" in proc.stdout


@NEEDS_CPU0
def test_a_core_list_with_a_comma_reaches_taskset_whole(tmp_path: Path) -> None:
    """Settings split at commas; the core list must not (``0,1`` once became ``taskset -c 0 1``)."""
    if not {0, 1} <= os.sched_getaffinity(0):
        pytest.skip("needs CPUs 0 and 1")
    proc = _run(tmp_path, "0,1", "c.db", "Reacher-v5:acp:SEARCH=1")
    (run,) = _runs(proc.stdout)
    assert run["CPUS"] == "0,1" or run["CPUS"] == "0-1"


@NEEDS_CPU0
def test_a_failed_entry_is_reported_and_the_queue_goes_on(tmp_path: Path) -> None:
    proc = _run(tmp_path, "0", "c.db", "Reacher-v5:acp", "Pusher-v5:ap", rc=3)
    assert proc.stdout.count("rc=3") == 2 and proc.returncode == 0


def test_too_few_arguments_is_a_one_line_usage_error(tmp_path: Path) -> None:
    proc = _run(tmp_path, "0", "c.db")
    assert proc.returncode == 2 and proc.stderr.strip().startswith("usage: benchmarks/queue.sh")
    assert len(proc.stderr.strip().splitlines()) == 1
