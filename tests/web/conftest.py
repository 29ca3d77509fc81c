"""The console under test: a SQLite database copied from the migrated template, a data dir
with one small processed episode (tests.conversion.processed_fixture: two cameras, 20 frames
of 8x6 pixels), and the app behind a Starlette TestClient."""

from __future__ import annotations

import os
import shutil
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from sqlalchemy.orm import Session, sessionmaker
from starlette.testclient import TestClient

from raiden_platform.db.engine import make_engine, make_session_factory, session_scope
from raiden_platform.db.models import Episode
from raiden_platform.db.states import ProcessingState, Verdict
from raiden_platform.storage import LocalObjectStore
from raiden_platform.web.app import create_app
from raiden_platform.web.config import WebConfig
from raiden_platform.web.guard import CSRF_FIELD
from raiden_platform.web.processed import ProcessedFiles
from tests.conversion.processed_fixture import CAMERAS, write_episode
from tests.fixtures.rows import add_episode, seed_catalog

FRAMES = 20


@dataclass
class Console:
    data_dir: Path
    sessions: sessionmaker[Session]
    client: TestClient
    episode_id: uuid.UUID  # processed, on disk
    others: list[uuid.UUID]  # not processed
    config: WebConfig

    def episode(self, episode_id: uuid.UUID | None = None) -> Episode:
        with session_scope(self.sessions) as session:
            row = session.get(Episode, episode_id or self.episode_id)
            assert row is not None
            session.expunge(row)
            return row

    def csrf(self, page: str) -> str:
        """The CSRF token of the review form on an episode page's HTML."""
        marker = f'name="{CSRF_FIELD}" value="'
        start = page.index(marker) + len(marker)
        return page[start : page.index('"', start)]

    def review(self, episode_id: uuid.UUID | None = None, **form: str):  # type: ignore[no-untyped-def]
        """Load the episode page, then post its review form with `form` on top."""
        target = episode_id or self.episode_id
        page = self.client.get(f"/episodes/{target}")
        fields = {
            "csrf": self.csrf(page.text),
            "revision": str(self.episode(target).review_revision),
            "excluded_shown": "1",
            **form,
        }
        return self.client.post(f"/episodes/{target}/review", data=fields, follow_redirects=False)


def make_console(tmp_path: Path, sqlite_template: Path, **config: object) -> Iterator[Console]:
    """The console on a fresh database, which RAIDEN_DATABASE_URL names too (for `raiden`
    commands a test runs against it)."""
    database = tmp_path / "raiden.db"
    shutil.copy(sqlite_template, database)
    engine = make_engine(f"sqlite:///{database}")
    sessions = make_session_factory(engine)
    os.environ["RAIDEN_DATABASE_URL"] = f"sqlite:///{database}"  # undone by clean_environ
    data_dir = tmp_path / "data"
    paths = write_episode(data_dir)
    with session_scope(sessions) as session:
        seed_catalog(session, tasks=("pick_cube", "stack"), teachers=("ada", "bob"))
        episode = add_episode(session, 0, cameras=CAMERAS, verdict=Verdict.PENDING)
        episode.processing_state = ProcessingState.UPLOADED
        episode.processed_path = paths.processed.relative_to(data_dir).as_posix()
        episode.processed_frame_count = FRAMES
        others = [add_episode(session, i, task="stack", teacher="bob").id for i in range(3)]
        episode_id = episode.id
    files = ProcessedFiles(
        data_dir, lambda: LocalObjectStore(data_dir / "object-store"), tmp_path / "cache"
    )
    web = WebConfig(
        sessions=sessions,
        files=files,
        reviewer="tester",
        prefect_ui_url="http://127.0.0.1:4200",
        **config,
    )  # type: ignore[arg-type]
    with TestClient(create_app(web), base_url="http://127.0.0.1:8765") as client:
        yield Console(data_dir, sessions, client, episode_id, others, web)
    engine.dispose()


@pytest.fixture
def console(tmp_path: Path, sqlite_template: Path) -> Iterator[Console]:
    yield from make_console(tmp_path, sqlite_template)


@pytest.fixture(scope="session")
def browser(tmp_path_factory: pytest.TempPathFactory) -> Iterator[object]:
    """One headless Chromium (a persistent context) for every browser test of the session."""
    from tests.web.browser import chromium

    with chromium(tmp_path_factory.mktemp("chromium-profile")) as context:
        yield context
