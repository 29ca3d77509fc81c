"""Migration 0005: the indexes on the expressions the episode list sorts by (frames,
duration), that the sorted list's query can use them on both backends, and that they come
and go with upgrade and downgrade."""

from __future__ import annotations

import pytest
from sqlalchemy import Engine, text

from raiden_platform.db import browse, migrate
from raiden_platform.db.engine import make_engine

SORT_INDEXES = {"frames": "ix_episodes_sort_frames", "duration": "ix_episodes_sort_duration"}


def _index_names(engine: Engine) -> set[str]:
    # Not the inspector: SQLite's reflection skips (with a warning) expression indexes.
    if engine.dialect.name == "sqlite":
        sql = "SELECT name FROM sqlite_master WHERE type = 'index' AND tbl_name = 'episodes'"
    else:
        sql = "SELECT indexname FROM pg_indexes WHERE tablename = 'episodes'"
    with engine.connect() as conn:
        return {row[0] for row in conn.execute(text(sql))}


def _plan(engine: Engine, sort: str, descending: bool) -> str:
    """The plan of the list's page query sorted by `sort`. On PostgreSQL sequential scans and
    sorts are priced out, so a small table shows whether the index can serve the order at
    all (the planner still sorts when it cannot)."""
    query = browse.page_ids(browse.EpisodeQuery(sort=sort, descending=descending), offset=950)
    compiled = query.compile(dialect=engine.dialect)  # with its parameters bound, as it runs
    params = compiled.params
    with engine.begin() as conn:
        if engine.dialect.name == "sqlite":
            ordered = tuple(params[name] for name in compiled.positiontup or ())
            rows = conn.exec_driver_sql(f"EXPLAIN QUERY PLAN {compiled}", ordered)
            return "\n".join(row[-1] for row in rows)
        conn.execute(text("SET LOCAL enable_seqscan = off"))
        conn.execute(text("SET LOCAL enable_sort = off"))
        return "\n".join(row[0] for row in conn.exec_driver_sql(f"EXPLAIN {compiled}", params))


@pytest.mark.parametrize("descending", [True, False])
@pytest.mark.parametrize("sort", sorted(SORT_INDEXES))
def test_the_sorted_list_reads_its_index(engine: Engine, sort: str, descending: bool) -> None:
    plan = _plan(engine, sort, descending)
    assert SORT_INDEXES[sort] in plan, plan
    assert "TEMP B-TREE" not in plan and "Sort" not in plan, plan


def test_the_indexes_come_and_go_with_the_migration(empty_db_url: str) -> None:
    engine = make_engine(empty_db_url)
    try:
        migrate.upgrade(engine)
        assert set(SORT_INDEXES.values()) <= _index_names(engine)
        migrate.downgrade(engine, "0004")
        assert migrate.current_revision(engine) == "0004"
        assert not set(SORT_INDEXES.values()) & _index_names(engine)
        assert "ix_episodes_created_at" in _index_names(engine)  # the others stay
        migrate.upgrade(engine)
        assert set(SORT_INDEXES.values()) <= _index_names(engine)
        assert "TEMP B-TREE" not in _plan(engine, "frames", True)
    finally:
        engine.dispose()
