from __future__ import annotations

import os
from pathlib import Path

import pytest

from acpstudy.errors import StorageError
from acpstudy.storage import default_artifact_location, open_storage, redact


@pytest.mark.parametrize(("url", "message"), [
    ("acpstudy.db", "malformed storage URL 'acpstudy.db'"),
    ("sqlite://", "malformed storage URL"),
    ("redis://localhost:6379", "unsupported storage URL scheme 'redis'"),
    ("postgresql://", "malformed storage URL"),
    ("postgresql://u@host:port/db", "the port is not a number"),
    ("journal://", "needs a path"),
    ("sqlite:////no/such/folder/x.db", "folder '/no/such/folder' does not exist"),
])
def test_malformed_urls(url: str, message: str) -> None:
    with pytest.raises(StorageError, match=message.replace("(", r"\(").replace(")", r"\)")):
        open_storage(url)


def test_unreachable_postgresql_is_one_line() -> None:
    with pytest.raises(StorageError) as info:
        open_storage("postgresql://postgres:secret@127.0.0.1:1/test")
    text = str(info.value)
    assert text.startswith("cannot connect to 'postgresql://postgres:***@127.0.0.1:1/test'")
    assert "\n" not in text and "secret" not in text


def test_sqlite_is_created_in_wal_mode(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'a.db'}"
    storage = open_storage(url)
    with storage.engine.connect() as conn:  # type: ignore[attr-defined]
        mode = conn.exec_driver_sql("PRAGMA journal_mode").scalar()
    assert mode == "wal"


def test_reading_a_missing_file_creates_nothing(tmp_path: Path) -> None:
    with pytest.raises(StorageError, match="the file does not exist"):
        open_storage(f"sqlite:///{tmp_path / 'missing.db'}", create=False)
    with pytest.raises(StorageError, match="the journal file does not exist"):
        open_storage(f"journal://{tmp_path / 'missing.log'}", create=False)
    assert os.listdir(tmp_path) == []


def test_artifact_locations_and_redaction(tmp_path: Path) -> None:
    assert default_artifact_location("sqlite:///runs/acpstudy.db") == "runs/acpstudy-artifacts"
    assert default_artifact_location(None) == "acpstudy-artifacts"
    assert default_artifact_location("postgresql://u@h/db") == "acpstudy-artifacts"
    assert redact("postgresql://u:pw@h:5432/db") == "postgresql://u:***@h:5432/db"
    journal = open_storage(f"journal://{tmp_path / 'j.log'}")
    assert type(journal).__name__ == "JournalStorage"
