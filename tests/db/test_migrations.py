from __future__ import annotations

import warnings

from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import Column, Integer, MetaData, Table, inspect, text
from sqlalchemy.exc import SAWarning
from sqlalchemy.schema import CreateIndex

from raiden_platform.db import migrate
from raiden_platform.db.engine import make_engine
from raiden_platform.db.models import FAILED_CHECKS_INDEX, LIVE_EPISODE_INDEX, Base

TABLES = {
    "rigs",
    "teachers",
    "tasks",
    "camera_configs",
    "calibrations",
    "episodes",
    "episode_files",
    "validation_checks",
    "processing_runs",
    "episode_reviews",
}


def _diff(engine, metadata: MetaData) -> list[object]:  # type: ignore[no-untyped-def]
    # SQLite's reflection skips expression indexes (with a warning), and so the comparison
    # does on both sides; tests/db/test_sort_indexes.py checks those of migration 0005.
    with engine.connect() as conn, warnings.catch_warnings():
        warnings.filterwarnings("ignore", "Skipped unsupported reflection of expression-based",
                                SAWarning)  # fmt: skip
        warnings.filterwarnings("ignore", "autogenerate skipping metadata-specified expression",
                                UserWarning)  # fmt: skip
        context = MigrationContext.configure(conn, opts={"compare_type": True})
        return list(compare_metadata(context, metadata))


def test_upgrade_downgrade_upgrade(empty_db_url: str) -> None:
    engine = make_engine(empty_db_url)
    try:
        assert migrate.current_revision(engine) is None
        migrate.upgrade(engine)
        assert migrate.current_revision(engine) == migrate.head_revision()
        names = inspect(engine)
        assert set(names.get_table_names()) >= TABLES
        assert set(names.get_view_names()) >= {"episode_status", "task_summary"}
        migrate.downgrade(engine, "base")
        assert migrate.current_revision(engine) is None
        remaining = inspect(engine)
        assert not (TABLES & set(remaining.get_table_names()))
        assert not remaining.get_view_names()
        migrate.upgrade(engine)
        assert migrate.current_revision(engine) == migrate.head_revision()
    finally:
        engine.dispose()


def test_models_and_migrations_agree(engine) -> None:  # type: ignore[no-untyped-def]
    assert _diff(engine, Base.metadata) == []


def test_the_comparison_would_notice_a_difference(engine) -> None:  # type: ignore[no-untyped-def]
    """Guard for the test above: a model change the migrations lack shows up as a diff."""
    changed = MetaData(naming_convention=Base.metadata.naming_convention)
    for table in Base.metadata.tables.values():
        table.to_metadata(changed)
    Table("not_migrated", changed, Column("id", Integer, primary_key=True))
    diff = _diff(engine, changed)
    assert any(entry[0] == "add_table" for entry in diff)  # type: ignore[index]


def test_the_partial_indexes_are_partial_in_the_models_as_in_the_database(engine) -> None:  # type: ignore[no-untyped-def]
    """The comparison above ignores an index's WHERE. The models give PostgreSQL's only when
    `make_engine` makes a PostgreSQL engine (so SQLite processes never load that dialect)."""
    where_in_db = {
        "sqlite": "SELECT sql FROM sqlite_master WHERE type = 'index' AND name = :name",
        "postgresql": "SELECT indexdef FROM pg_indexes WHERE indexname = :name",
    }[engine.dialect.name]
    for index in (LIVE_EPISODE_INDEX, FAILED_CHECKS_INDEX):
        with engine.connect() as connection:
            in_db = connection.execute(text(where_in_db), {"name": index.name}).scalar_one()
        assert " WHERE " in in_db
        assert " WHERE " in str(CreateIndex(index).compile(dialect=engine.dialect))
