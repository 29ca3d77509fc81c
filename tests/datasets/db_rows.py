"""Uploaded episodes in the database, as the processing flow leaves them, for dataset tests."""

from __future__ import annotations

import json
import uuid
from pathlib import Path
from typing import Any

from sqlalchemy.orm import Session, sessionmaker

from raiden_platform.conversion.pipeline import convert_episode
from raiden_platform.db import runs
from raiden_platform.db.engine import session_scope
from raiden_platform.db.models import Episode
from raiden_platform.db.states import ProcessingState
from tests.fixtures.rows import add_episode


def add_uploaded(
    session: Session, index: int, conversion_key: str | None = None, **overrides: Any
) -> Episode:
    """An episode that went through process-episode: uploaded, with an align run that recorded
    its conversion key."""
    episode = add_episode(session, index, **overrides)
    episode.processing_state = ProcessingState.UPLOADED
    episode.processed_path = f"processed/{episode.task.name}/{index:04d}"
    reconvert(session, episode, conversion_key or uuid.uuid4().hex * 2)
    session.flush()
    return episode


def reconvert(session: Session, episode: Episode, conversion_key: str) -> None:
    run_id = runs.start_run(
        session,
        episode.id,
        runs.Stage.ALIGN,
        flow_run_id=None,
        converter_version="1.2",
        parameters={"conversion_key": conversion_key},
    )
    runs.finish_run(session, run_id, runs.RunOutcome.COMPLETED)


def convert_as_uploaded(
    sessions: sessionmaker[Session], data_dir: Path, episode_ids: list[uuid.UUID]
) -> None:
    """Convert registered raw episodes here and record them as process-episode leaves them
    (uploaded, processed path, an align run with the conversion key): for the dataset flow
    tests that are not about processing, without a processing flow run each."""
    with session_scope(sessions) as session:
        for episode_id in episode_ids:
            episode = session.get_one(Episode, episode_id)
            processed = f"processed/{episode.raw_path.split('/', 1)[1]}"
            convert_episode(data_dir / episode.raw_path, data_dir / processed)
            meta = json.loads((data_dir / processed / "metadata.json").read_text())
            episode.processing_state = ProcessingState.UPLOADED
            episode.processed_path = processed
            reconvert(session, episode, str(meta["conversion_key"]))
