"""Engines and sessions. Callers build an engine from a URL and pass a session factory on."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from sqlalchemy import create_engine, event, text
from sqlalchemy.engine import URL, Engine, make_url
from sqlalchemy.exc import ArgumentError, DBAPIError
from sqlalchemy.orm import Session, sessionmaker

from raiden_platform.errors import ConfigError, DatabaseUnavailableError, DataDirError
from raiden_platform.settings import redact_url

SQLITE_BUSY_TIMEOUT_MS = 30_000


def _sqlite_file(url: URL) -> Path | None:
    if url.get_backend_name() != "sqlite" or url.database in (None, "", ":memory:"):
        return None
    return Path(str(url.database))


def _ensure_writable_dir(directory: Path) -> None:
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DataDirError(
            f"cannot create {directory}: {exc.strerror}; set RAIDEN_DATA_DIR to a writable place"
        ) from None
    if not os.access(directory, os.W_OK | os.X_OK):
        raise DataDirError(f"{directory} is not writable; set RAIDEN_DATA_DIR to a writable place")


def _configure_sqlite(engine: Engine) -> None:
    # pysqlite's own transaction handling defers BEGIN and can fail lock upgrades with
    # SQLITE_BUSY without waiting; take the write lock up front instead (SQLAlchemy docs,
    # "Serializable isolation / Savepoints / Transactional DDL").
    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection: Any, _record: Any) -> None:
        dbapi_connection.isolation_level = None
        cursor = dbapi_connection.cursor()
        cursor.execute("PRAGMA journal_mode=WAL")
        cursor.execute(f"PRAGMA busy_timeout={SQLITE_BUSY_TIMEOUT_MS}")
        cursor.execute("PRAGMA foreign_keys=ON")
        cursor.execute("PRAGMA synchronous=NORMAL")
        cursor.close()

    @event.listens_for(engine, "begin")
    def _on_begin(connection: Any) -> None:
        connection.exec_driver_sql("BEGIN IMMEDIATE")


def make_engine(url: str, **engine_kwargs: Any) -> Engine:
    """An engine for `url`. SQLite gets WAL mode, a busy timeout and foreign keys; its
    directory is created if missing. PostgreSQL gets the models' partial-index WHERE
    (`models.use_postgresql`)."""
    try:
        parsed = make_url(url)
    except ArgumentError:
        raise ConfigError(f"invalid database URL {redact_url(url)!r}") from None
    sqlite_file = _sqlite_file(parsed)
    if sqlite_file is not None:
        _ensure_writable_dir(sqlite_file.parent.absolute())
        engine_kwargs.setdefault("connect_args", {"timeout": SQLITE_BUSY_TIMEOUT_MS / 1000})
    else:
        engine_kwargs.setdefault("pool_pre_ping", True)
    engine = create_engine(parsed, **engine_kwargs)
    if parsed.get_backend_name() == "sqlite":
        _configure_sqlite(engine)
    elif parsed.get_backend_name() == "postgresql":
        from raiden_platform.db.models import use_postgresql

        use_postgresql()
    return engine


def describe(engine: Engine) -> str:
    """The engine's URL without its password, for messages."""
    return engine.url.render_as_string(hide_password=True)


def check_connection(engine: Engine) -> None:
    """Connect once; raise DatabaseUnavailableError naming host and port (never the password)."""
    try:
        with engine.connect() as connection:
            connection.execute(text("SELECT 1"))
    except DBAPIError as exc:
        url = engine.url
        where = f"{url.host or 'localhost'}:{url.port or 'default port'}"
        if url.get_backend_name() == "sqlite":
            where = url.database or ":memory:"
        reason = str(exc.orig).strip().splitlines()[0] if exc.orig else type(exc).__name__
        if url.password:
            reason = reason.replace(str(url.password), "***")
        raise DatabaseUnavailableError(
            f"cannot connect to the database at {where} ({describe(engine)}): {reason}"
        ) from None


def make_session_factory(engine: Engine) -> sessionmaker[Session]:
    return sessionmaker(engine, expire_on_commit=False)


@contextmanager
def session_scope(factory: sessionmaker[Session]) -> Iterator[Session]:
    """One transaction: commit on success, roll back on any error."""
    with factory() as session, session.begin():
        yield session
