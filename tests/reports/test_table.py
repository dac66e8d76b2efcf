"""Table I's rows for the paper's 15 tasks, the penalised means and the paper's numbers beside
ours, from collected results built in memory (no storage, no figures: milliseconds)."""

from __future__ import annotations

import csv
import dataclasses
import io

import pytest

from acpstudy.records import SeedResult
from acpstudy.reports.collect import Collection, MethodResult
from acpstudy.reports.paper import paper_average
from acpstudy.reports.table import table_one, to_csv, to_markdown
from acpstudy.tasks import PAPER_TASKS

BUDGET = 10_000


def _result(task: str, method: str, fine: list[int | None], *, pre: int = 100) -> MethodResult:
    """Seeds reaching G_tar after ``fine`` fine-tuning steps; None: missed within BUDGET."""
    seeds = []
    for i, n in enumerate(fine):
        reached = n is not None
        n_fine = n if n is not None else BUDGET
        seeds.append(SeedResult(seed=1000 + i, n_exp=pre, n_rol=0, n_fro=0, n_fine=n_fine, n_tot=pre + n_fine,
                                reached=reached, value=pre + n_fine, final_return=0.0))
    return MethodResult(task=task, method=method, study=f"{task}-{method}", trial=0, per_seed=tuple(seeds),
                        curves=(), reevaluated=True, source=f"{task}-{method}")


@pytest.fixture
def collection() -> Collection:
    c = Collection(storage="sqlite:///memory")
    ip = "InvertedPendulum-v5"
    c.results[(ip, "np")] = _result(ip, "np", [4900, 5900, 6900], pre=0)
    c.results[(ip, "ap")] = _result(ip, "ap", [1900, 2900, None])  # one seed missed
    c.results[(ip, "acp")] = _result(ip, "acp", [900, 900, 900])
    cp = "CartPole-v1"  # not a paper task: listed after the paper's
    c.results[(cp, "acp")] = _result(cp, "acp", [400, 400, 400])
    return c


def test_paper_rows_come_in_table_one_order_with_or_without_studies(collection: Collection) -> None:
    table = table_one(collection, tasks=PAPER_TASKS)
    assert [r.task for r in table.rows] == [*PAPER_TASKS, "CartPole-v1"]
    assert "Walker2d-v5: no study yet; its row shows 'n/a'" in table.problems
    # without the paper's tasks asked for, only tasks with studies, sorted
    assert [r.task for r in table_one(collection).rows] == ["CartPole-v1", "InvertedPendulum-v5"]


def test_penalised_reduction_counts_the_missed_seed_at_its_budget(collection: Collection) -> None:
    table = table_one(collection, tasks=PAPER_TASKS)
    row = next(r for r in table.rows if r.task == "InvertedPendulum-v5")
    assert row.reductions["ap"] == 100.0  # the paper's rule: AP did not converge
    ap_penalised = (2000 + 3000 + 10_100) / 3
    assert row.penalised_n_tot("ap") == pytest.approx(ap_penalised)
    assert row.penalised["ap"] == pytest.approx(100 * (1 - 1000 / ap_penalised))
    assert row.penalised["pirl"] is None  # no PIRL study
    assert table.penalised["np"].tasks == ("InvertedPendulum-v5",)
    assert table.penalised["np"].mean == pytest.approx(100 * (1 - 1000 / 5900))


def test_csv_holds_15_paper_rows_with_the_papers_numbers(collection: Collection) -> None:
    rows = list(csv.DictReader(io.StringIO(to_csv(table_one(collection, tasks=PAPER_TASKS)))))
    by_env = {r["env"]: r for r in rows}
    assert [r["env"] for r in rows[:15]] == [t.split("-v")[0] for t in PAPER_TASKS]
    ip = by_env["InvertedPendulum"]
    assert float(ip["acp_n_tot"]) == 1000 and float(ip["paper_acp_n_tot"]) == 3100
    assert ip["acp_at_most_paper"] == "yes"
    assert ip["ap_n_reached"] == "2" and ip["ap_n_tot"] == ""  # strict mean undefined, penalised given
    assert float(ip["ap_n_tot_penalised"]) == pytest.approx((2000 + 3000 + 10_100) / 3)
    assert by_env["Walker2d"]["acp_n_tot"] == "" and by_env["Walker2d"]["acp_at_most_paper"] == "n/a"
    assert float(by_env["Walker2d"]["paper_acp_n_tot"]) == 56100
    assert by_env["CartPole"]["paper_acp_n_tot"] == ""  # not a paper task
    assert float(by_env["average_mean_vs_np"]["paper_reduction_vs_np"]) == pytest.approx(86.08, abs=0.01)
    assert float(by_env["average_penalised_vs_ap"]["penalised_reduction_vs_ap"]) == pytest.approx(
        100 * (1 - 1000 / ((2000 + 3000 + 10_100) / 3)))


def test_markdown_puts_ours_next_to_the_papers(collection: Collection) -> None:
    md = to_markdown(table_one(collection, tasks=PAPER_TASKS))
    line = next(x for x in md.splitlines() if x.startswith("| InvertedPendulum | 5.9 |"))
    cells = [c.strip() for c in line.strip("|").split("|")]
    # NP ours/paper, AP ours/paper, PIRL ours/paper, ACP ours/paper, ACP <= paper
    assert cells[1:] == ["5.9", "27.4", "≥5.0 (2/3)", "4.5", "n/a", "4.4", "1.0", "3.1", "yes"]
    assert f"| {paper_average('ap'):.1f}% |" in md and "30.9%" in md


def test_csv_says_where_acp_started_and_how_its_critic_fitted(collection: Collection) -> None:
    ip = "InvertedPendulum-v5"
    acp = collection.results[(ip, "acp")]
    seeds = tuple(dataclasses.replace(s, pretrained_return=900.0 + 10 * i, critic_heldout_ev=0.5 if i else None,
                                      critic_episodes=2 * i or None, t_ext=1100) for i, s in enumerate(acp.per_seed))
    collection.results[(ip, "acp")] = dataclasses.replace(acp, per_seed=seeds, target=950.0)
    row = next(r for r in csv.DictReader(io.StringIO(to_csv(table_one(collection)))) if r["env"] == "InvertedPendulum")
    assert float(row["acp_step0_return"]) == 910.0 and float(row["acp_critic_heldout_ev"]) == 0.5  # seeds with one
    assert float(row["acp_t_ext"]) == 1100 and float(row["target"]) == 950 and row["ap_step0_return"] == ""
    assert float(row["acp_critic_episodes"]) == 3.0  # seeds 1 and 2 (2, 4 episodes); seed 0 predates the record
    rows = csv.DictReader(io.StringIO(to_csv(table_one(collection, tasks=PAPER_TASKS))))
    walker = next(r for r in rows if r["env"] == "Walker2d")  # a row without ACP runs
    assert walker["acp_critic_episodes"] == ""


def test_every_cell_states_its_trial_count(collection: Collection) -> None:
    key = ("InvertedPendulum-v5", "acp")
    collection.results[key] = dataclasses.replace(collection.results[key], trials=8)
    table = table_one(collection, tasks=PAPER_TASKS)
    row = next(r for r in csv.DictReader(io.StringIO(to_csv(table))) if r["env"] == "InvertedPendulum")
    assert row["acp_trials"] == "8" and row["np_trials"] == "1" and row["pirl_trials"] == ""
    assert "InvertedPendulum np 1 trial / 3 seeds, ap 1 trial / 3 seeds, acp 8 trials / 3 seeds" in to_markdown(table)


def test_the_ours_vs_paper_figure_marks_lower_bounds(collection: Collection) -> None:
    from acpstudy.reports.figures import paper_figure

    fig = paper_figure(table_one(collection, tasks=PAPER_TASKS))
    assert fig is not None and fig.categories == ("InvertedPendulum",) and fig.logy  # tasks with ACP or AP only
    by_label = {s.label: s.y for s in fig.series}
    assert by_label["ACP ours"] == (1.0,) and by_label["ACP paper"] == (3.1,) and by_label["AP paper"] == (4.5,)
    assert by_label["AP ours"] == pytest.approx(((2000 + 3000 + 10_100) / 3 / 1000,))  # penalised: a lower bound
    ours = {s.label: s for s in fig.series if s.label.endswith("ours")}
    assert ours["AP ours"].partial == (True,) and ours["AP ours"].texts == ("2/3",)  # hatched, its seeds above it
    assert ours["ACP ours"].partial == (False,) and ours["ACP ours"].texts == ("",)
    assert fig.notes and "lower bound" in fig.notes[0]
    from acpstudy.reports.figures import to_plotly  # the dashboard's copy hatches the same bars

    bars = {d.name: d for d in to_plotly(fig).data}
    assert bars["AP ours"].marker.pattern.shape == ("/",) and bars["AP ours"].text == ("2/3",)


def test_the_reduction_figure_cuts_its_axis_below_a_loss_of_several_hundred_percent_and_says_so(
        collection: Collection) -> None:
    from acpstudy.reports.figures import REDUCTION_FLOOR, reduction_figure

    table = table_one(collection, tasks=PAPER_TASKS)
    fig = reduction_figure(table)
    assert fig is not None and fig.ylim is None and not fig.notes  # nothing below the floor: the data's axis
    (row,) = [r for r in table.rows if r.reductions.get("pirl") is not None or r.reductions.get("ap") is not None]
    far = dataclasses.replace(row, reductions={**row.reductions, "pirl": -656.7},
                              reduction_cis={**row.reduction_cis, "pirl": (-4350.0, -60.0)})
    fig = reduction_figure(dataclasses.replace(table, rows=[far if r is row else r for r in table.rows]))
    assert fig is not None and fig.ylim == (REDUCTION_FLOOR, 110.0)
    assert fig.notes == ("axis cut at -200%: InvertedPendulum vs PIRL: -657% (CI -4350 to -60%)",)
    assert -656.7 in next(s for s in fig.series if s.label == "vs PIRL").y  # the value itself is kept


def test_a_cell_that_reached_on_more_seeds_ranks_before_one_that_reached_on_none() -> None:
    """Among studies of one cell where no study reached on every seed, the lower penalised mean is
    chosen (a search trial with 2 of 3 seeds over a default pass with none), not the first by name."""
    from acpstudy.reports.collect import _rank

    ip = "InvertedPendulum-v5"
    none = dataclasses.replace(_result(ip, "acp", [None, None, None]), reevaluated=False, budget=BUDGET)
    two = dataclasses.replace(_result(ip, "acp", [3000, None, 5000]), reevaluated=False, budget=BUDGET)
    every = dataclasses.replace(_result(ip, "acp", [9000, 9000, 9000]), reevaluated=False, budget=BUDGET)
    assert sorted([none, two, every], key=_rank) == [every, two, none]
    assert two.penalised() == [3100.0, 10_100.0, 5100.0]


def test_a_screening_search_s_one_seed_trial_is_a_cell_only_once_re_evaluated() -> None:
    """A search on one seed per trial (table1.sh's SEARCH_SEEDS=1) ranks its trials on seed 0
    alone; its best beats the 3-seed default pass only after its 3 fresh seeds."""
    from acpstudy.reports.collect import _rank

    ip = "InvertedPendulum-v5"
    default = dataclasses.replace(_result(ip, "acp", [9000, 9000, 9000]), reevaluated=False, budget=BUDGET)
    lucky = dataclasses.replace(_result(ip, "acp", [1000]), reevaluated=False, budget=BUDGET)
    assert min([lucky, default], key=_rank) is default
    fresh = dataclasses.replace(_result(ip, "acp", [4000, None, 6000]), reevaluated=True, budget=BUDGET)
    assert min([lucky, default, fresh], key=_rank) is fresh


def test_the_measured_penalised_mean_leaves_out_tasks_where_both_missed_everywhere(collection: Collection) -> None:
    hopper = "Hopper-v5"  # NP and ACP miss every seed: NP's 1e6 budget against ACP's 10k is no saving
    collection.results[(hopper, "np")] = dataclasses.replace(_result(hopper, "np", [None], pre=0), budget=1_000_000)
    collection.results[(hopper, "acp")] = _result(hopper, "acp", [None, None, None])
    table = table_one(collection, tasks=PAPER_TASKS)
    assert table.penalised["np"].tasks == ("Hopper-v5", "InvertedPendulum-v5")
    assert table.penalised_measured["np"].tasks == ("InvertedPendulum-v5",)
    assert table.penalised_measured["np"].mean == pytest.approx(100 * (1 - 1000 / 5900))
    by_env = {r["env"]: r for r in csv.DictReader(io.StringIO(to_csv(table)))}
    assert float(by_env["average_penalised_measured_vs_np"]["penalised_reduction_vs_np"]) == pytest.approx(
        100 * (1 - 1000 / 5900))
    markdown = to_markdown(table)
    assert "penalised, some seed reached (tasks)" in markdown
    assert "leaves out the tasks where both methods missed" in markdown and "vs NP Hopper." in markdown


def test_the_markdown_says_nothing_is_left_out_when_nothing_is(collection: Collection) -> None:
    table = table_one(collection, tasks=PAPER_TASKS)
    assert all(table.penalised[x].tasks == table.penalised_measured[x].tasks for x in table.penalised)
    assert "leaves out the tasks" not in to_markdown(table)


def test_a_task_outside_the_registry_is_a_row_of_its_whole_id_beside_the_paper_s(collection: Collection) -> None:
    """Ant-v4 (the task Ant's G_tar was measured on) and the paper's Ant-v5 in one storage: two
    rows, not two called "Ant"; Ant-v4 is still set beside the paper's Ant row."""
    for task in ("Ant-v5", "Ant-v4"):
        collection.results[(task, "acp")] = _result(task, "acp", [90_000, 95_000, 100_000])
    by_env = {r["env"]: r for r in csv.DictReader(io.StringIO(to_csv(table_one(collection))))}
    assert {"Ant", "Ant-v4", "CartPole"} <= set(by_env)
    assert float(by_env["Ant-v4"]["paper_acp_n_tot"]) == float(by_env["Ant"]["paper_acp_n_tot"]) == 98_700
    assert by_env["Ant-v4"]["acp_at_most_paper"] == "yes"
