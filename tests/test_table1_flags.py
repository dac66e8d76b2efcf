"""benchmarks/table1_flags.sh: which evaluation flags the default passes and the searches get."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

FLAGS = Path(__file__).resolve().parents[1] / "benchmarks" / "table1_flags.sh"
SETTINGS = ("EVAL_SCREEN", "EVAL_FAR", "EVAL_CONFIRM", "SEARCH_EVAL_SCREEN", "EVAL_SCREEN_Z", "SEARCH_EVAL_FAR")


def flags(function: str, task: str, **settings: str) -> str:
    env = {"PATH": "/usr/bin:/bin", **settings}
    script = f"set -euo pipefail; . {FLAGS}; {function} {task}"
    proc = subprocess.run(["bash", "-c", script], env=env, capture_output=True, text=True, timeout=30)
    assert proc.returncode == 0, proc.stderr
    return " ".join(proc.stdout.split())


def test_the_default_passes_take_the_screen_only_where_episodes_are_1000_steps() -> None:
    assert flags("eval_flags", "Hopper-v5", EVAL_SCREEN="5") == "--eval-every 2000 --eval-screen 5"
    assert flags("eval_flags", "Reacher-v5", EVAL_SCREEN="5") == "--eval-every 1000"
    assert flags("eval_flags", "Hopper-v5") == "--eval-every 2000"  # nothing set: nothing added (set -u holds)
    assert flags("eval_flags", "InvertedPendulum-v5", EVAL_FAR="5") == "--eval-every 1000"
    assert flags("eval_flags", "Ant-v5", EVAL_FAR="5", EVAL_CONFIRM="2") == \
        "--eval-every 2000 --eval-far-every 10000 --eval-confirm 2"


@pytest.mark.parametrize(("settings", "expected"), [
    # the screen's test needs a screen: the default pass's, or the search's own
    ({"EVAL_SCREEN": "5", "EVAL_SCREEN_Z": "3"}, "--set eval.screen_z=3"),
    ({"EVAL_SCREEN_Z": "3"}, ""),
    ({"SEARCH_EVAL_SCREEN": "5", "EVAL_SCREEN_Z": "3"}, "--eval-screen 5 --set eval.screen_z=3"),
    # where the default pass screens already, the search does not add a second --eval-screen
    ({"EVAL_SCREEN": "5", "SEARCH_EVAL_SCREEN": "3"}, ""),
    ({"SEARCH_EVAL_FAR": "5"}, "--eval-far-every 10000"),
    ({"SEARCH_EVAL_FAR": "5", "EVAL_FAR": "5"}, ""),  # the default pass's far evaluations already
])
def test_a_search_adds_what_its_default_pass_does_not_have(settings: dict[str, str], expected: str) -> None:
    assert flags("search_eval_flags", "Hopper-v5", **settings) == expected


def test_tasks_evaluated_every_1000_steps_get_no_search_screen_and_the_pendulums_no_far_evaluations() -> None:
    assert flags("search_eval_flags", "Pusher-v5", SEARCH_EVAL_SCREEN="5", EVAL_SCREEN_Z="3") == ""
    assert flags("search_eval_flags", "InvertedDoublePendulum-v5", SEARCH_EVAL_FAR="5") == ""
    assert flags("search_eval_flags", "FetchPush-v4", SEARCH_EVAL_FAR="5") == "--eval-far-every 5000"
