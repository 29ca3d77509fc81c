"""The Python example of docs/review.md runs as written."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from sqlalchemy.orm import Session, sessionmaker

from raiden_platform.db import reviews
from raiden_platform.db.engine import session_scope
from tests.fixtures.rows import add_episode, seed_catalog

DOC = Path(__file__).resolve().parents[2] / "docs" / "review.md"


def _example(name: str) -> str:
    match = re.search(
        rf"<!-- readme-example: {name} -->\n```python\n(.*?)```", DOC.read_text(), re.S
    )
    assert match, f"no example {name!r} in {DOC}"
    return match.group(1)


def test_the_curation_example(
    sessions: sessionmaker[Session],
    db_url: str,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.setenv("RAIDEN_DATABASE_URL", db_url)
    with session_scope(sessions) as session:
        seed_catalog(session)
        kept, gone = add_episode(session, 0), add_episode(session, 1)
        kept.processed_frame_count = gone.processed_frame_count = 100
        session.flush()
        reviews.review(
            session, kept.id, reviews.ReviewChange(keep_ranges=((10, 30),)), reviewer="a"
        )
        reviews.review(session, gone.id, reviews.ReviewChange(excluded=True), reviewer="a")
    exec(compile(_example("curation"), str(DOC), "exec"), {})
    lines = capsys.readouterr().out.splitlines()
    assert "pick_cube 0 success False ((10, 30),) 20" in lines
    assert "pick_cube 1 success True None 0" in lines
