"""benchmarks/eval_screen.py's replay on a hand-made run: what it stops, where, and what it saves."""

from __future__ import annotations

from typing import Any

from benchmark_scripts import load_script

eval_screen = load_script("eval_screen")


def _point(steps: int, returns: list[float]) -> dict[str, Any]:
    return {"steps": steps, "returns": returns, "lengths": [10] * len(returns)}


def _run() -> dict[str, Any]:
    """G_tar 10, trivial return 0. Point 2's full mean reaches G_tar, but its first three
    episodes are low (a screen of 3 stops it); point 3 reaches with a high head; point 4, past
    where the run would stop, reaches with a low head again."""
    low_head, high_head = [6.0, 6.0, 6.0, 14.0, 14.0, 14.0], [12.0, 12.0, 12.0, 9.0, 9.0, 9.0]
    return {"target": 10.0, "r0": 0.0, "points": [
        _point(0, [1.0] * 6), _point(100, [3.0] * 6), _point(200, low_head), _point(300, high_head),
        _point(400, low_head), _point(500, [1.0] * 6)]}


def test_a_low_head_at_g_tar_is_a_miss_and_moves_n_fine_to_the_next_passing_point() -> None:
    rep = eval_screen.replay(_run(), k=3, at=0.7)
    assert (rep["n_fine"], rep["n_fine_screened"], rep["missed"]) == (200, 300, 1)
    # the run goes past its first crossing: every inner point at G_tar counts, the one after the stop too
    assert (rep["crossings"], rep["crossings_stopped"]) == (3, 2)
    # screened: point 1 (3 < 7) and point 2 ran their heads only; the full run stops at point 2
    assert rep["eval_steps"] == 3 * 60
    assert rep["eval_steps_screened"] == 60 + 30 + 30 + 60


def test_a_screen_of_every_episode_stops_nothing_at_g_tar() -> None:
    rep = eval_screen.replay(_run(), k=6, at=0.7)
    assert (rep["n_fine_screened"], rep["missed"], rep["crossings_stopped"]) == (200, 0, 0)
