"""`raiden label` writes the review history, as the web console does."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from raiden_platform.cli.app import app
from raiden_platform.db import reviews
from raiden_platform.db.engine import make_engine, make_session_factory, session_scope
from tests.fixtures.rows import add_episode, seed_catalog


def test_label_is_recorded_with_the_reviewer(db_url: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("RAIDEN_DATABASE_URL", db_url)
    monkeypatch.setenv("RAIDEN_USER", "grace")
    engine = make_engine(db_url)
    sessions = make_session_factory(engine)
    try:
        with session_scope(sessions) as session:
            seed_catalog(session)
            episode_id = add_episode(session, 0).id
        result = CliRunner().invoke(app, ["label", "pick_cube/0", "failure"])
        assert result.exit_code == 0, result.output
        with session_scope(sessions) as session:
            (entry,) = reviews.history(session, episode_id)
        assert (entry.field, entry.old_value, entry.new_value, entry.reviewer) == (
            "verdict", "success", "failure", "grace"
        )  # fmt: skip
    finally:
        engine.dispose()
