"""benchmarks/above_paper.py: the kinds of miss, and the count by the expert's algorithm."""

from __future__ import annotations

import sys

from benchmark_scripts import BENCHMARKS, load_script

sys.path.insert(0, str(BENCHMARKS))  # the script imports its neighbour acp_vs_ap as the scripts run
above_paper = load_script("above_paper")


def _row(task: str, algo: str, reached: int, *, n_tot: float = 200e3, paper: float = 100e3, best: float = 1.0):
    return above_paper.Row(task=task, n_tot=n_tot, reached=reached, seeds=3, paper=paper, rule="zoo PPO, 1e6 steps",
                           expert=f"{algo} 0.70", start=0.5, best=best, final=best, ev=0.5, algo=algo)


def test_tasks_are_counted_by_their_expert_s_algorithm_family():
    rows = [_row("Swimmer", "ppo", 3), _row("HumanoidStandup", "ppo", 0, best=0.6),
            _row("Walker2d", "td3", 0, best=0.5), _row("Pusher", "sac", 3), _row("Hopper", "tqc", 1, best=0.95)]
    text = above_paper.table(rows, missing=[])
    assert ("By the expert's algorithm: with PPO experts ACP reached on every seed on 1 of 2 tasks (Swimmer); "
            "with off-policy experts ACP reached on every seed on 1 of 3 tasks (Pusher).") in text
    assert "| Walker2d | 200.0 (0/3) | 100.0 | zoo PPO, 1e6 steps | td3 0.70 |" in text
    kinds = {line for line in text.splitlines() if line.startswith("* **")}
    assert kinds == {"* **reached, later** (2): Swimmer, Pusher",
                     "* **misses far below** (2): HumanoidStandup, Walker2d", "* **misses near G_tar** (1): Hopper"}


def test_no_count_by_algorithm_without_experts():
    row = _row("Reacher", "", 3, n_tot=50e3)
    text = above_paper.table([row], missing=["Ant"])
    assert "By the expert's algorithm" not in text
    assert "* **at most the paper's** (1): Reacher" in text
    assert "| Ant | n/a |" in text


def test_the_critic_s_episodes_beside_its_explained_variance():
    """One rollout episode means the critic's held-out set is that episode's own tail: the table
    says so beside the EV; seeds that recorded nothing (before the field existed) show only the EV."""
    import dataclasses

    rows = [dataclasses.replace(_row("Walker2d", "ppo", 0, best=0.5), episodes=(1, 1, 1)),
            dataclasses.replace(_row("Hopper", "tqc", 0, best=0.5), episodes=(1, 4)), _row("Ant", "td3", 0, best=0.5)]
    lines = {line.split(" |")[0]: line for line in above_paper.table(rows, missing=[]).splitlines()}
    assert "| 0.50 (1 ep.) | misses far below |" in lines["| Walker2d"]
    assert "| 0.50 (1-4 ep.) |" in lines["| Hopper"] and "| 0.50 | misses far below |" in lines["| Ant"]
