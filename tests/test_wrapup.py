"""benchmarks/wrapup.sh, the reproduction's wrap-up: every report, in the order they read each other,
from the committed storage; --snapshot first copies the working storage into it, whole.

BIN is a stand-in whose ``acpstudy`` and ``python`` print what they were given (``python -c``, the
script's own snippets, runs the real interpreter), so the test sees what each report's script would
receive, and the storages are temporary SQLite files, not the repository's.
"""

from __future__ import annotations

import os
import sqlite3
import subprocess
import sys
from pathlib import Path

from acpstudy.tasks import PAPER_TASKS

ROOT = Path(__file__).resolve().parents[1]
WRAPUP = ROOT / "benchmarks" / "wrapup.sh"
ORDER = ["export", "study_cost.py", "acp_vs_ap.py", "readme_tables.py", "curve_noise.py", "above_paper.py",
         "seed_sets.py", "variant.py"]

STAND_IN = """#!{python}
import os, sys
if sys.argv[1:2] == ["-c"]:
    os.execv({python!r}, [{python!r}, *sys.argv[1:]])
if os.path.basename(sys.argv[0]) == "acpstudy":
    name, args = sys.argv[1], ["acpstudy", *sys.argv[1:]]
else:
    name = os.path.basename(sys.argv[1])
    args = [name, *sys.argv[2:]]
print("CALL", *args)
sys.exit(1 if name == os.environ.get("FAIL") else 0)
"""

def _bin(tmp_path: Path) -> Path:
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir(exist_ok=True)
    for name in ("acpstudy", "python"):
        path = bin_dir / name
        path.write_text(STAND_IN.format(python=sys.executable))
        path.chmod(0o755)
    return bin_dir


def _storage(path: Path, trials: int) -> None:
    with sqlite3.connect(path) as db:
        db.execute("CREATE TABLE IF NOT EXISTS trials (n INTEGER)")
        db.executemany("INSERT INTO trials VALUES (?)", [(i,) for i in range(trials)])


def _run(tmp_path: Path, *args: str, fail: str | None = None) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "BIN": str(_bin(tmp_path)), "DB": str(tmp_path / "out" / "studies.db"),
           "PYTHONPATH": str(ROOT)}
    env.pop("FAIL", None)
    if fail is not None:
        env["FAIL"] = fail
    return subprocess.run(["bash", str(WRAPUP), *args], env=env, capture_output=True, text=True, timeout=120)


def _calls(stdout: str) -> list[list[str]]:
    return [line.split()[1:] for line in stdout.splitlines() if line.startswith("CALL ")]


def test_every_report_runs_in_order_on_the_committed_storage(tmp_path: Path) -> None:
    (tmp_path / "out").mkdir()
    _storage(tmp_path / "out" / "studies.db", 1)
    proc = _run(tmp_path)
    assert proc.returncode == 0, proc.stderr
    calls = _calls(proc.stdout)
    assert [c[0] if c[0] != "acpstudy" else c[1] for c in calls] == ORDER
    url = f"sqlite:///{tmp_path / 'out' / 'studies.db'}"
    export = calls[0]
    assert export[export.index("--storage") + 1] == url and "--no-reeval" in export
    # Table I keeps to the paper's 15, each named
    assert [export[i + 1] for i, a in enumerate(export) if a == "--task"] == list(PAPER_TASKS)
    acp_vs_ap = calls[2]  # reads the table the export just wrote
    assert acp_vs_ap[acp_vs_ap.index("--table") + 1] == str(tmp_path / "out" / "table1.csv")
    assert calls[3][1:] == [str(tmp_path / "out" / "README.md")]
    assert all(c[c.index("--storage") + 1] == url for c in calls if "--storage" in c)
    assert "[8/8] variant:" in proc.stdout


def test_a_failing_step_stops_the_wrapup_naming_it(tmp_path: Path) -> None:
    (tmp_path / "out").mkdir()
    _storage(tmp_path / "out" / "studies.db", 1)
    proc = _run(tmp_path, fail="acp_vs_ap.py")
    assert proc.returncode == 1
    assert proc.stderr.strip().splitlines()[-1].startswith("wrapup: step acp_vs_ap failed (rc 1)")
    assert [c[0] for c in _calls(proc.stdout)][-1] == "acp_vs_ap.py"  # readme_tables and after: not run


def test_snapshot_replaces_the_committed_storage_whole(tmp_path: Path) -> None:
    (tmp_path / "out").mkdir()
    committed, work = tmp_path / "out" / "studies.db", tmp_path / "work.db"
    _storage(committed, 1)
    db = sqlite3.connect(work)
    db.execute("PRAGMA journal_mode=WAL")
    db.execute("CREATE TABLE trials (n INTEGER)")
    db.executemany("INSERT INTO trials VALUES (?)", [(i,) for i in range(5)])
    db.commit()  # held open: the rows are in the -wal file, which the copy must include
    try:
        proc = _run(tmp_path, "--snapshot", str(work))
    finally:
        db.close()
    assert proc.returncode == 0, proc.stderr
    with sqlite3.connect(committed) as copy:
        assert copy.execute("SELECT COUNT(*) FROM trials").fetchone() == (5,)
    assert not (tmp_path / "out" / "studies.db.tmp").exists()


def test_bad_input_is_one_line_and_leaves_the_storage_alone(tmp_path: Path) -> None:
    (tmp_path / "out").mkdir()
    committed = tmp_path / "out" / "studies.db"
    _storage(committed, 3)
    before = committed.read_bytes()
    for args, message in ((["--snapshot", str(tmp_path / "missing.db")], "wrapup: no working storage at"),
                          (["--snapshot"], "wrapup: --snapshot needs"), (["--bogus"], "wrapup: unknown argument")):
        proc = _run(tmp_path, *args)
        assert proc.returncode == 2
        assert len(proc.stderr.strip().splitlines()) == 1 and proc.stderr.startswith(message)
        assert _calls(proc.stdout) == []
    assert committed.read_bytes() == before
    committed.unlink()
    proc = _run(tmp_path)
    assert proc.returncode == 2 and proc.stderr.startswith("wrapup: no storage at")
