"""benchmarks/readme_tables.py: a README's copies of report tables follow the reports."""

from __future__ import annotations

from pathlib import Path

import pytest
from benchmark_scripts import load_script

readme_tables = load_script("readme_tables")

_REPORT = """# Table I

Means first:

| method | mean |
|---|---:|
| NP | 43.3% |

Next to the paper's Table I (steps in thousands):

| task | ACP ours | ACP paper |
|---|---:|---:|
| Reacher | 131.1 | 58.7 |
| HumanoidStandup | ≥246.2 (2/3) | 68.6 |

Notes after the table.
"""

_README = """# Reproduction

Prose before.

<!-- copied from table1.md: the table after "Next to the paper's Table I" -->
| task | ACP ours | ACP paper |
|---|---:|---:|
| Reacher | 131.1 | 58.7 |
| HumanoidStandup | ≥302.0 (0/3) | 68.6 |
<!-- end of copy -->

Prose after, kept as it is.
"""


def test_a_stale_copy_is_replaced_by_the_report_s_table_and_nothing_else_moves(tmp_path: Path, capsys) -> None:
    (tmp_path / "table1.md").write_text(_REPORT)
    readme = tmp_path / "README.md"
    readme.write_text(_README)
    readme_tables.main([str(readme)])
    text = readme.read_text()
    assert text == _README.replace("≥302.0 (0/3)", "≥246.2 (2/3)")  # the table after the heading, not the first
    assert "updated" in capsys.readouterr().out
    readme_tables.main([str(readme)])  # again: nothing to do
    assert readme.read_text() == text and "already current" in capsys.readouterr().out

    # a row more in the report: the copy grows with it, the prose after it stays
    (tmp_path / "table1.md").write_text(_REPORT.replace("| Reacher |", "| Swimmer | 116.7 | 49.2 |\n| Reacher |"))
    readme_tables.main([str(readme)])
    assert "| Swimmer | 116.7 | 49.2 |\n| Reacher |" in readme.read_text()
    assert readme.read_text().endswith("<!-- end of copy -->\n\nProse after, kept as it is.\n")


@pytest.mark.parametrize(("readme_text", "report_text", "message"), [
    (_README, None, "^readme_tables: cannot read .*table1.md: No such file or directory$"),
    (_README, _REPORT.replace("Next to the paper's", "Beside the paper's"),
     "^readme_tables: .*table1.md has no line starting with \"Next to the paper's Table I\"$"),
    (_README, _REPORT.split("Next to")[0] + "Next to the paper's Table I\n\nno table here\n",
     "^readme_tables: .*table1.md has no table after \"Next to the paper's Table I\"$"),
    (_README.replace("<!-- end of copy -->\n", ""), _REPORT,
     "^readme_tables: .*README.md:5: the block copied from table1.md has no '<!-- end of copy -->' after it$"),
    ("# Nothing copied here\n", _REPORT, "^readme_tables: .*README.md has no block"),
])
def test_bad_input_is_one_line_and_the_readme_stays(tmp_path: Path, readme_text: str, report_text: str | None,
                                                    message: str) -> None:
    if report_text is not None:
        (tmp_path / "table1.md").write_text(report_text)
    readme = tmp_path / "README.md"
    readme.write_text(readme_text)
    with pytest.raises(SystemExit, match=message):
        readme_tables.main([str(readme)])
    assert readme.read_text() == readme_text
