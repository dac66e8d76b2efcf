"""Storages for studies, and the artifact store beside them.

* ``sqlite:///path/to/file.db`` — the default (``sqlite:///acpstudy.db`` in the working
  directory): no server. Opened with WAL journaling and a long busy timeout, so that several
  workers on one machine never fail with "database is locked".
* ``postgresql://user@host:5432/db`` (and ``mysql+pymysql://...``) — for many machines.
* ``journal:///path/to/file.log`` — Optuna's journal file storage (no heartbeats there, so a
  killed worker's trial stays RUNNING; prefer an RDB storage for long studies).

Heartbeats (RDB only): a worker beats every ``heartbeat_interval`` seconds; a RUNNING trial
without a beat for ``grace_period`` seconds is marked FAIL when any worker next looks, and is
re-enqueued (at most 3 times) by Optuna's ``RetryHeartbeatStaleTrialCallback``.

Artifacts (experts, demonstrations, final models) go into an Optuna artifact store: a folder
(default: ``<storage file stem>-artifacts`` beside a SQLite file, else ``./acpstudy-artifacts``),
or ``s3://bucket/prefix`` through Optuna's ``Boto3ArtifactStore`` (needs ``boto3``).
"""

from __future__ import annotations

import os
import re
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit, urlunsplit

import optuna
from optuna.storages import BaseStorage, RDBStorage, RetryHeartbeatStaleTrialCallback

from ..errors import StorageError

__all__ = [
    "DEFAULT_STORAGE",
    "StorageOptions",
    "artifact_store",
    "default_artifact_location",
    "open_storage",
    "redact",
]

DEFAULT_STORAGE = "sqlite:///acpstudy.db"
_RDB_SCHEMES = (
    "sqlite", "postgresql", "postgresql+psycopg", "postgresql+psycopg2", "postgres", "mysql", "mysql+pymysql",
)


@dataclass(frozen=True)
class StorageOptions:
    heartbeat_interval: int = 10  #: seconds between a worker's heartbeats
    grace_period: int = 60  #: seconds without a heartbeat before a RUNNING trial is stale
    max_retry: int = 3  #: re-enqueues of a stale trial
    sqlite_timeout: float = 600.0  #: seconds a SQLite writer waits for the lock


def redact(url: str) -> str:
    """The URL with its password replaced by ``***`` (for messages and logs)."""
    parts = urlsplit(url)
    if parts.password:
        netloc = parts.netloc.replace(f":{parts.password}@", ":***@")
        return urlunsplit(parts._replace(netloc=netloc))
    return url


def _check_url(url: str) -> str:
    if not isinstance(url, str) or "://" not in url:
        raise StorageError(
            f"malformed storage URL {url!r}: expected e.g. sqlite:///acpstudy.db, "
            "postgresql://user@host:5432/db or journal:///path/file.log"
        )
    scheme = url.split("://", 1)[0].lower()
    if scheme == "journal":
        if not url[len("journal://") :]:
            raise StorageError(f"malformed storage URL {url!r}: journal:///path/to/file.log needs a path")
        return scheme
    if scheme not in _RDB_SCHEMES:
        raise StorageError(
            f"unsupported storage URL scheme {scheme!r} in {redact(url)!r}; use sqlite, postgresql, "
            "mysql+pymysql or journal"
        )
    if scheme == "sqlite":
        path = url[len("sqlite:///") :] if url.startswith("sqlite:///") else None
        if not path:
            raise StorageError(
                f"malformed storage URL {url!r}: expected sqlite:///relative/path.db or sqlite:////absolute/path.db"
            )
        parent = Path(path).parent
        if str(parent) and not parent.is_dir():
            raise StorageError(f"cannot open {url!r}: folder {str(parent)!r} does not exist")
    else:
        parts = urlsplit(url)
        if not parts.hostname or not parts.path.strip("/"):
            raise StorageError(f"malformed storage URL {redact(url)!r}: expected {scheme}://user@host:port/database")
        try:
            parts.port  # noqa: B018 - raises ValueError for a non-numeric port
        except ValueError:
            raise StorageError(f"malformed storage URL {redact(url)!r}: the port is not a number") from None
    return scheme


def _sqlite_pragmas(engine: Any) -> None:
    """WAL journaling: readers never block the writer, and the writer waits instead of failing."""
    from sqlalchemy import event

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection: Any, _record: Any) -> None:
        cursor = dbapi_connection.cursor()
        cursor.execute("PRAGMA journal_mode=WAL")
        cursor.execute("PRAGMA synchronous=NORMAL")
        cursor.close()


def open_storage(
    url: str | None = None, *, heartbeat: bool = True, options: StorageOptions | None = None, create: bool = True
) -> BaseStorage:
    """Open (and connect to) the storage at ``url``; raises a one-line :class:`StorageError`.

    ``create=False`` refuses a SQLite file or journal that does not exist yet, so that reading
    commands never leave an empty database behind.
    """
    url = url or DEFAULT_STORAGE
    options = options or StorageOptions()
    scheme = _check_url(url)
    if scheme == "journal":
        from optuna.storages.journal import JournalFileBackend, JournalStorage

        path = url[len("journal://") :]
        if not create and not Path(path).is_file():
            raise StorageError(f"no studies at {url!r}: the journal file does not exist")
        try:
            return JournalStorage(JournalFileBackend(path))
        except OSError as exc:
            raise StorageError(f"cannot open journal {url!r}: {exc}") from None
    if scheme == "sqlite" and not create and not Path(url[len("sqlite:///") :]).is_file():
        raise StorageError(f"no studies at {url!r}: the file does not exist")
    engine_kwargs: dict[str, Any] = {"pool_pre_ping": True}
    if scheme == "sqlite":
        engine_kwargs = {"connect_args": {"timeout": options.sqlite_timeout}}
    elif scheme.startswith("postgres"):
        engine_kwargs["connect_args"] = {"connect_timeout": 10}
    kwargs: dict[str, Any] = {}
    if heartbeat:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            retry = RetryHeartbeatStaleTrialCallback(max_retry=options.max_retry)
        kwargs = dict(
            heartbeat_interval=options.heartbeat_interval,
            grace_period=options.grace_period,
            heartbeat_stale_trial_callback=retry,
        )
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            if scheme == "sqlite":
                storage = _sqlite_storage(url, engine_kwargs, kwargs)
            else:
                storage = RDBStorage(url, engine_kwargs=engine_kwargs, **kwargs)
    except ImportError as exc:
        raise StorageError(f"no database driver for {redact(url)!r}: {exc}") from None
    except Exception as exc:  # sqlalchemy's OperationalError and friends: one line, no traceback
        raise StorageError(f"cannot connect to {redact(url)!r}: {_first_line(exc)}") from None
    return storage


def _sqlite_storage(url: str, engine_kwargs: dict[str, Any], kwargs: dict[str, Any]) -> RDBStorage:
    import sqlalchemy

    # Switch the file to WAL once, before Optuna's engine opens it (the mode persists in the file).
    engine = sqlalchemy.create_engine(url, **engine_kwargs)
    _sqlite_pragmas(engine)
    with engine.connect():
        pass
    engine.dispose()
    storage = RDBStorage(url, engine_kwargs=engine_kwargs, **kwargs)
    _sqlite_pragmas(storage.engine)
    return storage


def _first_line(exc: BaseException) -> str:
    text = str(getattr(exc, "orig", None) or exc).strip()
    return re.sub(r"\s+", " ", text.splitlines()[0] if text else type(exc).__name__)


def default_artifact_location(storage_url: str | None) -> str:
    """Beside a SQLite file: ``<stem>-artifacts``; otherwise ``./acpstudy-artifacts``."""
    url = storage_url or DEFAULT_STORAGE
    if url.startswith("sqlite:///"):
        path = Path(url[len("sqlite:///") :])
        return str(path.with_name(f"{path.stem}-artifacts"))
    if url.startswith("journal://"):
        path = Path(url[len("journal://") :])
        return str(path.with_name(f"{path.stem}-artifacts"))
    return "acpstudy-artifacts"


def artifact_store(location: str) -> Any:
    """An Optuna artifact store: a folder path, or ``s3://bucket`` (``AWS_ENDPOINT_URL`` for
    S3-compatible servers such as MinIO)."""
    if location.startswith("s3://"):
        try:
            import boto3
        except ImportError:
            raise StorageError("s3:// artifact stores need boto3: pip install 'acpstudy[s3]'") from None
        from optuna.artifacts import Boto3ArtifactStore

        bucket, _, prefix = location[len("s3://") :].partition("/")
        if prefix.strip("/"):
            raise StorageError(f"artifact store {location!r}: give a bucket only (s3://{bucket}); "
                               "Optuna's Boto3ArtifactStore has no key prefix")
        endpoint = os.environ.get("AWS_ENDPOINT_URL")
        client = boto3.client("s3", endpoint_url=endpoint) if endpoint else None
        return Boto3ArtifactStore(bucket, client=client)
    from optuna.artifacts import FileSystemArtifactStore

    Path(location).mkdir(parents=True, exist_ok=True)
    return FileSystemArtifactStore(location)
