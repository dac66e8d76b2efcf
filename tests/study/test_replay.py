"""``study replay``: a stored seed run again beside its record (real SQLite, a real worker's ACP
trial on InvertedPendulum, real PPO; a few seconds)."""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import sqlite3
from pathlib import Path

import optuna
import pytest

from acpstudy.cli import main
from acpstudy.records import ABSENT, Change, dict_changes
from acpstudy.study import create_study, run_worker


@pytest.fixture(scope="module")
def stored(tmp_path_factory: pytest.TempPathFactory, quick_spec, cache_dir: Path) -> Path:
    """A storage whose ACP study holds one finished trial of two seeds."""
    path = tmp_path_factory.mktemp("replay") / "s.db"
    url = f"sqlite:///{path}"
    create_study("ip-acp", quick_spec(method="acp", seeds=(0, 1), budget=512, **{"eval.every": 128}),
                 storage_url=url, cache_dir=cache_dir)
    run_worker("ip-acp", url, n_trials=1, cache_dir=cache_dir)
    return path


def _copy(stored: Path, tmp_path: Path) -> str:
    copy = tmp_path / "copy.db"
    with contextlib.closing(sqlite3.connect(stored)) as src, contextlib.closing(sqlite3.connect(copy)) as dst:
        src.backup(dst)  # the storage's write-ahead log too
    return f"sqlite:///{copy}"


def _digest(path: Path) -> dict[str, str]:
    """The storage file's and its write-ahead log's contents."""
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in path.parent.glob(path.name + "*")}


def _edit(url: str, key: str, edit) -> None:  # type: ignore[no-untyped-def]
    """Change trial 0's stored user attribute ``key`` as if it had been recorded so."""
    with contextlib.closing(sqlite3.connect(url.removeprefix("sqlite:///"))) as db, db:
        (trial_id,) = db.execute("SELECT trial_id FROM trials WHERE number = 0").fetchone()
        _edit_row(db, trial_id, key, edit)


def _edit_row(db: sqlite3.Connection, trial_id: int, key: str, edit) -> None:  # type: ignore[no-untyped-def]
    """The row itself: Optuna updates no finished trial."""
    (value,) = db.execute("SELECT value_json FROM trial_user_attributes WHERE trial_id = ? AND key = ?",
                          (trial_id, key)).fetchone()
    db.execute("UPDATE trial_user_attributes SET value_json = ? WHERE trial_id = ? AND key = ?",
               (json.dumps(edit(json.loads(value))), trial_id, key))


def test_a_stored_seed_repeats_exactly_and_nothing_is_written(
        stored: Path, cache_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    before = _digest(stored)
    argv = ["study", "replay", "--storage", f"sqlite:///{stored}", "--study", "ip-acp", "--trial", "0",
            "--cache-dir", str(cache_dir)]
    assert main([*argv, "--seed", "1", "--check"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("ip-acp trial 0, seed 1\nconfiguration: as recorded\n")
    assert "repeated: yes" in out and "evaluations, as recorded" in out
    recorded = optuna.load_study(study_name="ip-acp", storage=f"sqlite:///{stored}").trials[0].user_attrs
    n_tot = recorded["per_seed"][1]["n_tot"]
    assert any(line.split()[:1] == ["n_tot"] and line.split()[1:] == [f"{n_tot:,}"] * 2 for line in out.splitlines())
    assert main([*argv, "--json"]) == 0  # the default seed: the trial's first
    report = json.loads(capsys.readouterr().out)
    assert report["seed"] == 0 and report["repeated"] is True and report["outcome_changes"] == []
    assert report["now"]["n_tot"] == recorded["per_seed"][0]["n_tot"]
    assert _digest(stored) == before


def test_a_configuration_that_changed_since_the_record_is_named_and_checked(
        stored: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """As if the trial had run when BC's default was 7 epochs and no critic patience existed."""
    url = _copy(stored, tmp_path)

    def older(config: dict) -> dict:  # type: ignore[type-arg]
        config["bc"]["epochs"] = 7
        del config["critic"]["patience"]
        return config

    _edit(url, "config", older)
    _edit(url, "provenance", lambda p: {**p, "cpu": "Another CPU (torch AVX512)"})
    argv = ["study", "replay", "--storage", url, "--study", "ip-acp", "--trial", "0", "--config-only"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "versions: 1 difference(s)\n  cpu: Another CPU (torch AVX512) recorded, " in out  # the one change
    assert "configuration: 2 difference(s)\n  bc.epochs: 7 recorded, 20 now\n" in out
    assert f"  critic.patience: {ABSENT} recorded, 10 now\n" in out
    assert "repeated" not in out  # nothing ran
    assert main([*argv, "--check"]) == 1


def test_an_outcome_or_curve_unlike_the_record_is_not_repeated(
        stored: Path, tmp_path: Path, cache_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    url = _copy(stored, tmp_path)
    recorded = optuna.load_study(study_name="ip-acp", storage=url).trials[0].user_attrs
    n_tot = recorded["per_seed"][0]["n_tot"]
    second = recorded["curves"][0]["mean"][1]

    def per_seed(records: list) -> list:  # type: ignore[type-arg]
        records[0]["n_tot"] += 64
        return records

    def curves(records: list) -> list:  # type: ignore[type-arg]
        records[0]["mean"][1] += 1.0
        return records

    _edit(url, "per_seed", per_seed)
    _edit(url, "curves", curves)
    argv = ["study", "replay", "--storage", url, "--study", "ip-acp", "--trial", "0", "--cache-dir", str(cache_dir)]
    assert main([*argv, "--check"]) == 1
    out = capsys.readouterr().out
    assert "configuration: as recorded" in out and "repeated: no (n_tot, curve)" in out
    steps = recorded["curves"][0]["steps"][1]
    assert (f"curve: differs first at evaluation 1 (steps {steps:,} / {steps:,}): {round(second + 1.0, 4)} "
            f"recorded, {second} now") in out
    assert any(line.split()[:3] == ["n_tot", f"{n_tot + 64:,}", f"{n_tot:,}"] for line in out.splitlines())
    assert main(argv) == 0  # without --check a difference is reported, not an error


def test_what_cannot_be_replayed_is_a_one_line_error(
        stored: Path, capsys: pytest.CaptureFixture[str]) -> None:
    url = f"sqlite:///{stored}"
    for argv, message in (
        (["--trial", "5"], "study 'ip-acp' has no trial 5"),
        (["--trial", "0", "--seed", "7"],
         "trial 0 of study 'ip-acp' has no finished seed 7 (its finished seeds: 0, 1)"),
        (["--trial", "0", "--study", "no-such-study"], "no study 'no-such-study' in"),
    ):
        assert main(["study", "replay", "--storage", url, "--study", "ip-acp", *argv, "--config-only"]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and message in err, err


def test_dict_changes_names_each_differing_leaf() -> None:
    assert dict_changes({"a": {"b": 1, "c": [1, 2]}, "n": math.nan}, {"a": {"b": 1, "c": (1, 2)}, "n": math.nan}) == []
    assert dict_changes({"a": {"b": 1}, "x": 3}, {"a": {"b": 2, "d": None}}) == [
        Change("a.b", 1, 2), Change("a.d", ABSENT, None), Change("x", 3, ABSENT)]
    assert dict_changes("r1", "r2", "git revision") == [Change("git revision", "r1", "r2")]


def test_drift_names_the_default_passes_that_changed_and_replays_the_asked_ones(
        tmp_path: Path, quick_spec, cache_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """benchmarks/drift.py over a storage of two default passes, one recorded under an older BC
    default: that one is named with its field, the other replays exactly; an unknown --replay
    study is refused before anything runs."""
    from benchmark_scripts import load_script

    url = f"sqlite:///{tmp_path / 's.db'}"
    for method in ("ap", "acp"):
        create_study(f"InvertedPendulum-v5-{method}", quick_spec(method=method, budget=256, **{"eval.every": 128}),
                     storage_url=url, cache_dir=cache_dir)
        run_worker(f"InvertedPendulum-v5-{method}", url, n_trials=1, cache_dir=cache_dir)
    with contextlib.closing(sqlite3.connect(tmp_path / "s.db")) as db, db:  # AP's trial: as if BC had had 7 epochs
        (trial_id,) = db.execute("SELECT trial_id FROM trials JOIN studies USING (study_id) "
                                 "WHERE study_name = 'InvertedPendulum-v5-ap'").fetchone()
        _edit_row(db, trial_id, "config", lambda c: {**c, "bc": {**c["bc"], "epochs": 7}})
    drift = load_script("drift")
    out = tmp_path / "drift" / "drift.md"
    base = ["drift.py", "--storage", url, "--out", str(out), "--cache-dir", str(cache_dir)]
    monkeypatch.setattr("sys.argv", [*base, "--replay", "InvertedPendulum-v5-np"])
    with pytest.raises(SystemExit, match="no study InvertedPendulum-v5-np in"):
        drift.main()
    assert not out.exists()
    monkeypatch.setattr("sys.argv", [*base, "--replay", "InvertedPendulum-v5-acp"])
    drift.main()
    text = out.read_text()
    assert ("**1 of 2 default passes would run a different configuration today; 1 of 1 replayed seeds repeated "
            "exactly.**") in text
    ap_row = next(line for line in text.splitlines() if line.startswith("| InvertedPendulum-v5-ap |"))
    acp_row = next(line for line in text.splitlines() if line.startswith("| InvertedPendulum-v5-acp |"))
    assert "`bc.epochs` 7 → 20" in ap_row and ap_row.endswith("|  |")  # compared, not run
    assert "| same as today's | none | none | seed 0: n_tot" in acp_row and acp_row.endswith("; repeated |")
    assert [r["repeated"] for r in json.loads(out.with_suffix(".json").read_text())] == [None, True]
