"""The resources a flow run works with, built once per run from the settings: the only place
the flows make an engine or an object store. Everything below receives them as arguments."""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session, sessionmaker

from flows.retry import backoff, is_transient_db_error
from raiden_platform import episode as layout
from raiden_platform.db import migrate
from raiden_platform.db.engine import check_connection, make_engine, make_session_factory
from raiden_platform.db.processing import EpisodeWork
from raiden_platform.settings import Settings
from raiden_platform.storage import MANIFEST_NAME, EpisodeArea, ObjectStore, episode_key
from raiden_platform.storage.configured import store_for

STARTUP_DB_RETRIES = 2
STARTUP_DB_DELAY_S = 0.5


@dataclass(frozen=True)
class FlowContext:
    settings: Settings
    engine: Engine
    sessions: sessionmaker[Session]
    store: ObjectStore

    @property
    def data_dir(self) -> Path:
        return self.settings.data_dir

    def raw_dir(self, work: EpisodeWork) -> Path:
        return self.data_dir / work.raw_path

    def processed_dir(self, work: EpisodeWork) -> Path:
        return layout.episode_dir(self.data_dir, work.task, work.index, layout.PROCESSED_DIR)

    def key_prefix(self, work: EpisodeWork, area: EpisodeArea) -> str:
        """`<prefix>/<rig>/<task>/<uuid>/<area>` in the object store."""
        key = episode_key(
            self.settings.s3_prefix, work.rig, work.task, work.episode_id, area, MANIFEST_NAME
        )
        return key.rsplit("/", 1)[0]

    def episode_uri(self, work: EpisodeWork) -> str:
        """Where the episode lives in the store: its raw/ and processed/ are under this."""
        return self.store.uri(self.key_prefix(work, "raw").rsplit("/", 1)[0])


def worker_host() -> str:
    return socket.gethostname() or "localhost"


def worker_name(flow_run_id: str | None) -> str:
    """Who holds a claim: host, process and flow run, so a person can find it."""
    run = (flow_run_id or "no-run")[:8]
    return f"{worker_host()}:{os.getpid()}:{run}"


def _check_database(engine: Engine) -> None:
    """Reachable and at the current schema. A connection dropped between the pool's ping and
    the schema query (a server restart, an admin killing sessions) is tried again."""
    delays = backoff(STARTUP_DB_RETRIES, STARTUP_DB_DELAY_S)
    for delay in [*delays, None]:
        try:
            check_connection(engine)
            migrate.require_current(engine)
            return
        except Exception as exc:
            if delay is None or not is_transient_db_error(exc):
                raise
            time.sleep(delay)


@contextmanager
def flow_context(settings: Settings) -> Iterator[FlowContext]:
    """Connect to the database (which must be at the current schema) and the object store."""
    engine = make_engine(settings.resolved_database_url)
    try:
        _check_database(engine)
        store = store_for(settings)  # boto3's attempts per request; the flows retry on top
        yield FlowContext(settings, engine, make_session_factory(engine), store)
    finally:
        engine.dispose()
