"""Flow tests: one Prefect API for the whole session (`prefect_test_harness`, ~15 s), fixture
episodes recorded once (tests.fixtures.processing_episodes), and a `Processing` environment per
test: a data dir with its own copy of the episodes, registered in the test's database (both
backends), with the settings the flows read from the environment."""

from __future__ import annotations

import os
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from prefect.client.orchestration import get_client
from prefect.client.schemas.filters import (
    ArtifactFilter,
    ArtifactFilterKey,
    TaskRunFilter,
    TaskRunFilterFlowRunId,
)
from prefect.client.schemas.objects import Artifact as ArtifactResponse
from prefect.client.schemas.objects import TaskRun
from prefect.client.schemas.sorting import ArtifactSort
from prefect.settings import get_current_settings
from prefect.testing.utilities import prefect_test_harness
from sqlalchemy.orm import Session, sessionmaker

from raiden_platform.db.engine import session_scope
from raiden_platform.db.models import Episode
from tests.fixtures.episodes import RecordedEpisodes
from tests.fixtures.processing_episodes import register_copies
from tests.fixtures.s3 import ACCESS_KEY_ID, SECRET_ACCESS_KEY

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def installed_package(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """raiden-platform as `pip install` puts it on a worker: built as a wheel from this checkout
    and installed (not editable) into a directory of its own. First on PYTHONPATH, with a
    working directory outside the checkout, it is where `flows` and `raiden_platform` come
    from (this venv's editable install stays behind it). About 6 s."""
    root = tmp_path_factory.mktemp("installed")
    # Nothing to fetch (no dependencies; hatchling, the backend, is in the dev extras).
    pip = [sys.executable, "-m", "pip", "-q"]
    quiet = {"check": True, "capture_output": True, "timeout": 300}
    subprocess.run([*pip, "wheel", "--no-index", "--no-deps", "--no-build-isolation",
                    "-w", str(root / "wheel"), str(REPO)], **quiet)  # fmt: skip
    (wheel,) = (root / "wheel").glob("raiden_platform-*.whl")
    subprocess.run([*pip, "install", "--no-index", "--no-deps", "--no-compile",
                    "--target", str(root / "site"), str(wheel)], **quiet)  # fmt: skip
    return root / "site"


@pytest.fixture(scope="session", autouse=True)
def prefect_api() -> Iterator[str]:
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
        patch.setenv("PREFECT_LOGGING_TO_API_WHEN_MISSING_FLOW", "ignore")
        with prefect_test_harness(server_startup_timeout=240):
            url = get_current_settings().api.url
            assert url is not None
            yield url


#: What the CLI commands set in os.environ for the flows they run: undone after each test.
CLI_ENVIRONMENT = ("RAIDEN_CONFIG_FILE", "PREFECT_LOGGING_EXTRA_LOGGERS",
                   "PREFECT_LOGGING_TO_API_WHEN_MISSING_FLOW",
                   "PREFECT_LOGGING_HANDLERS_CONSOLE_LEVEL", "DO_NOT_TRACK")  # fmt: skip


@pytest.fixture(autouse=True)
def undo_cli_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in CLI_ENVIRONMENT:
        monkeypatch.setenv(name, "")  # recorded by monkeypatch, so restored afterwards
        monkeypatch.delenv(name)


@dataclass
class Processing:
    """One test's data dir, database and settings environment."""

    data_dir: Path
    db_url: str
    sessions: sessionmaker[Session]
    episodes: list[uuid.UUID]
    monkeypatch: pytest.MonkeyPatch
    env: dict[str, str] = field(default_factory=dict)

    def set(self, **values: str) -> None:
        for name, value in values.items():
            self.env[name] = value
            self.monkeypatch.setenv(name, value)

    def use_s3(self, endpoint: str, bucket: str) -> None:
        self.set(
            RAIDEN_S3_BUCKET=bucket,
            RAIDEN_S3_ENDPOINT_URL=endpoint,
            AWS_ACCESS_KEY_ID=ACCESS_KEY_ID,
            AWS_SECRET_ACCESS_KEY=SECRET_ACCESS_KEY,
            AWS_DEFAULT_REGION="us-east-1",
        )

    def episode(self, episode_id: uuid.UUID) -> Episode:
        with session_scope(self.sessions) as session:
            row = session.get(Episode, episode_id)
            assert row is not None
            session.expunge(row)
            return row

    def subprocess_env(self, prefect_api: str) -> dict[str, str]:
        """The environment for a worker process: the test's settings and the session's API."""
        return {
            **os.environ,
            **self.env,
            "PREFECT_API_URL": prefect_api,
            "PREFECT_SERVER_ANALYTICS_ENABLED": "false",
        }


@pytest.fixture
def processing(
    fixture_episodes: RecordedEpisodes,
    sessions: sessionmaker[Session],
    db_url: str,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> Processing:
    data_dir = tmp_path / "data"
    episodes = register_copies(fixture_episodes, data_dir, sessions)
    env = Processing(data_dir, db_url, sessions, episodes, monkeypatch)
    env.set(
        RAIDEN_DATA_DIR=str(data_dir),
        RAIDEN_DATABASE_URL=db_url,
        RAIDEN_UPLOAD_RETRY_DELAY_S="0.5",
        RAIDEN_DB_RETRY_DELAY_S="0.2",
        RAIDEN_EPISODE_CONCURRENCY="2",
    )
    return env


def latest_artifact(key: str) -> ArtifactResponse | None:
    """The newest version of the artifact `key` (through a client that is closed after)."""
    with get_client(sync_client=True) as client:
        found = client.read_artifacts(
            artifact_filter=ArtifactFilter(key=ArtifactFilterKey(any_=[key])),
            sort=ArtifactSort.CREATED_DESC,
            limit=1,
        )
    return found[0] if found else None


def task_runs_of(
    flow_run_id: uuid.UUID, expected: set[str], timeout_s: float = 15.0
) -> dict[str, TaskRun]:
    """The task runs of one flow run by name, once all of `expected` are there. Task-run states
    reach the API as events, after the flow returns, so a read right away can miss the last ones;
    and an unfiltered read is capped at the API's default page (200), which a test session
    outgrows."""
    deadline = time.monotonic() + timeout_s
    while True:
        with get_client(sync_client=True) as client:
            found = client.read_task_runs(
                task_run_filter=TaskRunFilter(
                    flow_run_id=TaskRunFilterFlowRunId(any_=[flow_run_id])
                )
            )
        by_name = {t.name: t for t in found}
        if expected <= set(by_name) or time.monotonic() > deadline:
            return by_name
        time.sleep(0.2)


def process_each(processing: Processing) -> None:
    """Process every episode, one flow run each (a sweep's subflows cost the test harness's
    SQLite server ~2 s each in lock retries; tests that are not about sweeping use this)."""
    from flows.process_episode import process_episode

    for episode_id in processing.episodes:
        assert process_episode(str(episode_id))["outcome"] == "uploaded"
