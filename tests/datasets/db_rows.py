"""Uploaded episodes in the database, as the processing flow leaves them, for dataset tests."""

from __future__ import annotations

import uuid
from typing import Any

from sqlalchemy.orm import Session

from raiden_platform.db import runs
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
