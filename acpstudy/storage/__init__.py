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

SQLite and several workers: Optuna pops a WAITING trial by reading its state with ``SELECT ...
FOR UPDATE`` and then writing RUNNING. SQLite ignores ``FOR UPDATE`` (and Python's sqlite3 runs
the SELECT outside any transaction), so two workers could both pop the same trial and run it
twice (Optuna issue #4621). Every trial state change on SQLite is therefore one conditional
``UPDATE ... WHERE state IN (...)`` that opens its transaction and so takes SQLite's write lock at
once, like ``BEGIN IMMEDIATE``: of two workers exactly one wins (:class:`_SQLiteStorage`).

Artifacts (experts, demonstrations, final models) go into an Optuna artifact store: a folder
(default: ``<storage file stem>-artifacts`` beside a SQLite file, else ``./acpstudy-artifacts``),
or ``s3://bucket/prefix`` through Optuna's ``Boto3ArtifactStore`` (needs ``boto3``). A study
records its folder as an absolute path (:func:`record_artifact_location`), so that a worker or a
dashboard started in another folder finds it.
"""

from __future__ import annotations

import datetime
import logging
import os
import re
import stat
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit, urlunsplit

import optuna
from optuna.storages import BaseStorage, RDBStorage
from optuna.trial import TrialState

from ..errors import StorageError

__all__ = [
    "ARTIFACTS_ATTR",
    "DEFAULT_STORAGE",
    "StorageOptions",
    "artifact_store",
    "default_artifact_location",
    "open_storage",
    "record_artifact_location",
    "redact",
    "resolve_artifact_location",
    "sqlite_path",
]

log = logging.getLogger(__name__)

#: The study user attribute holding the study's artifact store (a folder or s3://bucket).
ARTIFACTS_ATTR = "acpstudy.artifacts"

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
        import sqlite3
        import time

        cursor = dbapi_connection.cursor()
        # Switching a rollback-journal file to WAL needs it to itself, and SQLite answers "database
        # is locked" at once, busy timeout or not, while another process opens it at the same
        # moment (two re-evaluation queues claiming one study, 2026-12-23): wait, as a writer does.
        for attempt in range(100):
            try:
                cursor.execute("PRAGMA journal_mode=WAL")
                break
            except sqlite3.OperationalError as exc:
                if "locked" not in str(exc) or attempt == 99:
                    raise
                time.sleep(0.1)
        cursor.execute("PRAGMA synchronous=NORMAL")
        cursor.close()


def sqlite_path(url: str | None) -> Path | None:
    """The file of a ``sqlite:///`` (or ``journal://``) URL, None for a server."""
    url = url or DEFAULT_STORAGE
    for prefix in ("sqlite:///", "journal://"):
        if url.startswith(prefix) and url[len(prefix) :]:
            return Path(url[len(prefix) :])
    return None


def _read_only_reason(path: Path) -> str | None:
    """Why SQLite could not write ``path`` (None: it can), checked before anything is opened.

    The permission bits count even for root, who could write anyway: a file made read-only was
    made so on purpose. WAL needs the folder too, for the ``-wal`` and ``-shm`` files.
    """
    if path.exists():
        if not os.access(path, os.W_OK):
            return "the file is read-only (permissions, an immutable file or a read-only file system)"
        if stat.S_IMODE(path.stat().st_mode) & 0o222 == 0:
            return f"the file is read-only (mode {stat.S_IMODE(path.stat().st_mode):o})"
    folder = path.parent if str(path.parent) else Path(".")
    if not os.access(folder, os.W_OK):
        return f"its folder {str(folder)!r} is not writable (SQLite keeps its -wal and -shm files there)"
    return None


def open_storage(
    url: str | None = None,
    *,
    heartbeat: bool = True,
    options: StorageOptions | None = None,
    create: bool = True,
    write: bool = True,
    stale_trial_callback: Any = None,
) -> BaseStorage:
    """Open (and connect to) the storage at ``url``; raises a one-line :class:`StorageError`.

    ``create=False`` refuses a SQLite file or journal that does not exist yet, so that reading
    commands never leave an empty database behind. ``write=False`` (status, list, an export that
    writes nothing back) opens a read-only file too; otherwise a read-only SQLite file is refused
    before anything is opened, instead of failing at the first write with a traceback.
    ``stale_trial_callback`` (with ``heartbeat``) replaces Optuna's
    ``RetryHeartbeatStaleTrialCallback`` for the trials of dead workers.
    """
    url = url or DEFAULT_STORAGE
    options = options or StorageOptions()
    scheme = _check_url(url)
    path = sqlite_path(url)
    if write and path is not None and (reason := _read_only_reason(path)):
        raise StorageError(f"cannot write to {url!r}: {reason}")
    if scheme == "journal":
        from optuna.storages.journal import JournalFileBackend, JournalStorage

        journal = url[len("journal://") :]
        if not create and not Path(journal).is_file():
            raise StorageError(f"no studies at {url!r}: the journal file does not exist")
        try:
            return JournalStorage(JournalFileBackend(journal))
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
        retry = stale_trial_callback
        if retry is None:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
                retry = optuna.storages.RetryHeartbeatStaleTrialCallback(max_retry=options.max_retry)
        kwargs = dict(
            heartbeat_interval=options.heartbeat_interval,
            grace_period=options.grace_period,
            heartbeat_stale_trial_callback=retry,
        )
    # SQLite creates the -wal and -shm files of a WAL file on opening it, even a corrupted one
    companions = [] if path is None else [path.with_name(path.name + x) for x in ("-wal", "-shm")]
    existed = {c for c in companions if c.exists()}
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            if scheme == "sqlite":
                storage = _sqlite_storage(url, engine_kwargs, kwargs, write=write)
            else:
                storage = RDBStorage(url, engine_kwargs=engine_kwargs, **kwargs)
    except ImportError as exc:
        raise StorageError(f"no database driver for {redact(url)!r}: {exc}") from None
    except Exception as exc:  # sqlalchemy's OperationalError and friends: one line, no traceback
        if scheme == "sqlite":  # a file, not a server: "connect" would mislead
            for c in set(companions) - existed:  # what this failed open created, nothing else
                c.unlink(missing_ok=True)
            raise StorageError(f"cannot open {url!r}: {_first_line(exc)} (a corrupted or non-SQLite file?)") from None
        raise StorageError(f"cannot connect to {redact(url)!r}: {_first_line(exc)}") from None
    return storage


def _sqlite_storage(url: str, engine_kwargs: dict[str, Any], kwargs: dict[str, Any], *, write: bool) -> RDBStorage:
    import sqlalchemy

    if write:
        # Switch the file to WAL once, before Optuna's engine opens it (the mode persists in the file).
        engine = sqlalchemy.create_engine(url, **engine_kwargs)
        _sqlite_pragmas(engine)
        with engine.connect():
            pass
        engine.dispose()
    storage = _SQLiteStorage(url, engine_kwargs=engine_kwargs, **kwargs)
    if write:
        _sqlite_pragmas(storage.engine)
    return storage


class _SQLiteStorage(RDBStorage):
    """Optuna's RDBStorage with trial state changes that are atomic on SQLite (Optuna #4621).

    Optuna's ``set_trial_state_values`` reads the state (``FOR UPDATE``, which SQLite ignores),
    checks it and writes the new one: two workers popping the same WAITING trial both read
    WAITING and both run it, and two workers failing the same stale trial both re-enqueue it.
    Here the state change is the transaction's first statement, an ``UPDATE`` conditioned on the
    allowed previous states, so it holds SQLite's write lock from the start and exactly one
    caller sees its row changed.
    """

    def set_trial_state_values(
        self, trial_id: int, state: TrialState, values: Sequence[float] | None = None
    ) -> bool:
        import sqlalchemy
        from optuna.storages._rdb import models
        from optuna.storages._rdb.storage import _create_scoped_session

        table = models.TrialModel.__table__
        # RUNNING only from WAITING (a pop); a finished state from any unfinished one
        previous = (TrialState.WAITING,) if state == TrialState.RUNNING else (TrialState.WAITING, TrialState.RUNNING)
        now = datetime.datetime.now(datetime.timezone.utc).replace(tzinfo=None)  # Optuna stores naive UTC
        changes: dict[str, Any] = {"state": state}
        if state == TrialState.RUNNING:
            changes["datetime_start"] = now
        if state.is_finished():
            changes["datetime_complete"] = now
        try:
            with _create_scoped_session(self.scoped_session) as session:
                result = session.execute(
                    sqlalchemy.update(table)
                    .where(table.c.trial_id == trial_id, table.c.state.in_(previous))
                    .values(**changes)
                )
                if result.rowcount != 1:  # type: ignore[attr-defined]
                    trial = models.TrialModel.find_or_raise_by_id(trial_id, session)
                    self.check_trial_is_updatable(trial_id, trial.state)  # finished: UpdateFinishedTrialError
                    return False  # RUNNING already: another worker popped it
                if values is not None:
                    trial = models.TrialModel.find_or_raise_by_id(trial_id, session)
                    for objective, value in enumerate(values):
                        stored, kind = models.TrialValueModel.value_to_stored_repr(value)
                        row = models.TrialValueModel.find_by_trial_and_objective(trial, objective, session)
                        if row is None:
                            session.add(models.TrialValueModel(
                                trial_id=trial_id, objective=objective, value=stored, value_type=kind))
                        else:
                            row.value, row.value_type = stored, kind
        except sqlalchemy.exc.IntegrityError:
            return False
        return True


def _first_line(exc: BaseException) -> str:
    text = str(getattr(exc, "orig", None) or exc).strip()
    return re.sub(r"\s+", " ", text.splitlines()[0] if text else type(exc).__name__)


def record_artifact_location(location: str) -> str:
    """What a study records as its artifact store: ``s3://`` as given, a folder as an absolute path
    (relative to the working directory of ``study create``, whatever the later ones are)."""
    if "://" in location:
        return location
    return str(Path(location).expanduser().resolve())


def resolve_artifact_location(recorded: str | None, storage_url: str | None) -> str:
    """The artifact store a study recorded, usable from any working directory.

    Studies created before locations were recorded absolute hold a path relative to the folder
    ``study create`` ran in: it is looked for there (the working directory, if it is the same),
    beside the storage file, and under its own name beside the storage file; failing those, the
    default beside the storage, with a warning (an empty folder would hide the artifacts).
    """
    if not recorded:
        return record_artifact_location(default_artifact_location(storage_url))
    if "://" in recorded or Path(recorded).is_absolute():
        return recorded
    path = sqlite_path(storage_url)
    base = path.resolve().parent if path is not None else None
    candidates = [Path(recorded)]
    if base is not None:
        candidates += [base / recorded, base / Path(recorded).name]
    for candidate in candidates:
        if candidate.is_dir():
            return str(candidate.resolve())
    fallback = record_artifact_location(default_artifact_location(storage_url))
    log.warning("artifact folder %r (recorded relative to where the study was created) not found; using %s",
                recorded, fallback)
    return fallback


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
