"""`raiden label EP success` on a recorded episode sends the event a commit sends, so a serving
lab processes it at once instead of at the next sweep."""

from __future__ import annotations

import pytest
from sqlalchemy.orm import Session, sessionmaker

from raiden_platform.db.engine import session_scope
from raiden_platform.db.states import RecordingState, Verdict
from raiden_platform.recording import after_commit
from tests.fixtures.cli import run
from tests.fixtures.rows import add_episode, seed_catalog


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)
def test_labelling_success_announces_the_episode(
    sessions: sessionmaker[Session], db_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    with session_scope(sessions) as session:
        seed_catalog(session)
        pending = add_episode(session, 0, verdict=Verdict.PENDING).id
        kept = add_episode(session, 1, verdict=Verdict.PENDING,
                           recording_state=RecordingState.INCOMPLETE).id  # fmt: skip
    sent: list[after_commit.CommittedEpisode] = []
    monkeypatch.setattr(after_commit.RecordedEvents, "_emit", lambda self, item: sent.append(item))
    monkeypatch.setenv("RAIDEN_DATABASE_URL", db_url)
    monkeypatch.setenv("PREFECT_API_URL", "http://127.0.0.1:9/api")

    def label(ref: str, verdict: str) -> None:
        result = run("label", ref, verdict)
        assert result.exit_code == 0, result.output

    label("pick_cube/0", "success")
    assert [(e.episode_id, e.task, e.index, e.rig) for e in sent] == [
        (pending, "pick_cube", 0, "sim")
    ]
    label("pick_cube/0", "success")  # no change: nothing new to process
    label("pick_cube/0", "failure")
    label(str(kept), "success")  # an incomplete recording is never processed
    assert len(sent) == 1
