"""`process-episode` end to end on fixture episodes from the simulated rig."""

from __future__ import annotations

from flows.process_episode import process_episode
from raiden_platform.db import processing as db_processing
from raiden_platform.db.engine import session_scope
from raiden_platform.db.states import FileKind, ProcessingState
from tests.flows.conftest import Processing


def test_one_episode_is_processed_and_uploaded(processing: Processing) -> None:
    episode_id = processing.episodes[0]
    result = process_episode(str(episode_id))
    assert result["outcome"] == "uploaded", result
    row = processing.episode(episode_id)
    assert row.processing_state is ProcessingState.UPLOADED
    with session_scope(processing.sessions) as session:
        runs = db_processing.runs_of(session, episode_id)
        assert [r.stage for r in runs] == ["convert", "align", "validate", "upload"]
        files = db_processing.files_of(session, episode_id, FileKind.PROCESSED)
        assert files and all(f.s3_key for f in files)
