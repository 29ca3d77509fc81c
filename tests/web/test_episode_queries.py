"""The episode page's queries walk indexes: at 100,000 episodes a scan of the checks cost
36 ms of the page's CPU (bench/web_bench.py). Checked on SQLite's query plans."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

from sqlalchemy import event, text

from raiden_platform.db.engine import make_engine, make_session_factory, session_scope
from raiden_platform.db.runs import CheckRecord
from raiden_platform.web import episode_view
from tests.fixtures.rows import add_episode, seed_catalog, validation_run


def test_the_latest_checks_are_read_through_the_index(
    sqlite_template: Path, tmp_path: Path
) -> None:
    path = tmp_path / "raiden.db"
    shutil.copy(sqlite_template, path)
    engine = make_engine(f"sqlite:///{path}")
    sessions = make_session_factory(engine)
    with session_scope(sessions) as session:
        seed_catalog(session)
        episodes = [add_episode(session, i).id for i in range(3)]
        for episode_id in episodes:
            for run in range(2):
                check = CheckRecord(f"check_{run}", run == 0, "error", 1.0, 2.0, "")
                validation_run(session, episode_id, check)
    statements: list[tuple[str, Any]] = []

    def capture(conn: Any, cursor: Any, statement: str, parameters: Any, *_: Any) -> None:
        statements.append((statement, parameters))

    event.listen(engine, "before_cursor_execute", capture)
    with session_scope(sessions) as session:
        run_id, checks = episode_view.latest_checks(session, episodes[1])
    event.remove(engine, "before_cursor_execute", capture)
    assert [c.name for c in checks] == ["check_1"] and run_id is not None
    reads = [(s, p) for s, p in statements if "validation_checks" in s]
    assert len(reads) == 2
    with engine.connect() as conn:
        for statement, parameters in reads:
            plan = [row[-1] for row in conn.exec_driver_sql(f"EXPLAIN QUERY PLAN {statement}",
                                                            parameters)]  # fmt: skip
            assert any("USING" in step and "INDEX" in step for step in plan), plan
            assert not any(step.startswith("SCAN validation_checks") for step in plan), plan
        assert conn.execute(text("select count(*) from validation_checks")).scalar() == 6
    engine.dispose()
