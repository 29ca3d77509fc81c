"""Episodes imported from the upstream toolkit through every processing path: the flow the
`raiden.episode.recorded` event starts (`process-episode`), the sweep, reprocess and
`raiden process`, each converting, validating and uploading them as native episodes."""

from __future__ import annotations

from pathlib import Path

import pytest
from sqlalchemy.orm import Session, sessionmaker
from typer.testing import CliRunner

from flows.process_episode import process_episode
from flows.sweep import reprocess, sweep
from raiden_platform.cli.app import app
from raiden_platform.db import files
from raiden_platform.db.engine import session_scope
from raiden_platform.db.states import FileKind, ProcessingState
from raiden_platform.recording.upstream_db import UpstreamDatabase
from raiden_platform.recording.upstream_import import import_directory
from raiden_platform.storage import LocalObjectStore, sha256_file
from raiden_platform.storage.configured import LOCAL_STORE_DIR
from tests.fixtures.episodes import RecordedEpisodes
from tests.fixtures.upstream import make_upstream_episode, write_upstream_db
from tests.flows.conftest import Processing


@pytest.fixture
def imported(
    fixture_episodes: RecordedEpisodes,
    sessions: sessionmaker[Session],
    db_url: str,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> Processing:
    """The fixture recordings in upstream's layout (outside the data dir), imported with
    their verdicts (success: processed) from upstream's database."""
    data_dir = tmp_path / "data"
    for i, raw in enumerate(fixture_episodes.raw_dirs):
        make_upstream_episode(raw, tmp_path / "upstream", "pour_tea", i)
    database = UpstreamDatabase(write_upstream_db(tmp_path / "db", [
        {"task": "pour_tea", "index": i, "status": "success", "teacher": "Grace Hopper"}
        for i in range(3)]))  # fmt: skip
    results = import_directory(sessions, tmp_path / "upstream", data_dir, "imported", "lab",
                               upstream_db=database)  # fmt: skip
    assert [r.outcome for r in results] == ["imported"] * 3, [r.reason for r in results]
    env = Processing(data_dir, db_url, sessions, [r.episode_id for r in results if r.episode_id],
                     monkeypatch)  # fmt: skip
    env.set(RAIDEN_DATA_DIR=str(data_dir), RAIDEN_DATABASE_URL=db_url,
            RAIDEN_EPISODE_CONCURRENCY="2", RAIDEN_DB_RETRY_DELAY_S="0.2")  # fmt: skip
    return env


def _assert_uploaded(env: Processing, tmp_path: Path) -> None:
    store = LocalObjectStore(env.data_dir / LOCAL_STORE_DIR)
    for episode_id in env.episodes:
        row = env.episode(episode_id)
        assert row.processing_state is ProcessingState.UPLOADED, row.processing_error
        with session_scope(env.sessions) as session:
            raw = files.files_of(session, episode_id, FileKind.RAW)
            assert {f.relative_path for f in raw} >= {"metadata.json", "robot_data.npz"}
            for f in raw:  # upstream's own files, byte for byte, in the store
                assert f.s3_key is not None and sha256_file(store.root / f.s3_key) == f.sha256
    assert not list((tmp_path / "upstream").rglob("upstream.json"))  # nothing written there


# One backend: what differs by backend is the flows' own code, which their tests run on both.
@pytest.mark.parametrize("backend", ["postgresql"], indirect=True)
def test_every_processing_path_takes_imported_episodes(
    imported: Processing, tmp_path: Path
) -> None:
    first, second, _ = imported.episodes
    named = CliRunner().invoke(app, ["process", str(first)[:8]])  # `raiden process`
    assert named.exit_code == 0 and "1 of 1 episode uploaded" in named.stdout, named.output
    # What the `raiden.episode.recorded` trigger runs: process-episode with the event's UUID.
    assert process_episode(str(second))["outcome"] == "uploaded"
    assert sweep() == {"uploaded": 1}
    _assert_uploaded(imported, tmp_path)
    assert reprocess(task="pour_tea") == {"uploaded": 3}
    _assert_uploaded(imported, tmp_path)
