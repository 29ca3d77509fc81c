"""The columns are defined once, as Core tables (`db/tables.py`); the mapped classes of
`db/episode_models.py` only type them, so their annotations must name every column of their
table, and nothing else but their relationships."""

from __future__ import annotations

import inspect as pyinspect

import pytest
from sqlalchemy import inspect

from raiden_platform.db import episode_models, tables

CLASSES = [
    cls
    for _, cls in pyinspect.getmembers(episode_models, pyinspect.isclass)
    if issubclass(cls, episode_models.Base) and cls is not episode_models.Base
]


def test_every_table_of_db_tables_has_its_class() -> None:
    mapped = {cls.__table__.name for cls in CLASSES}
    assert mapped == {"rigs", "teachers", "tasks", "camera_configs", "calibrations", "episodes",
                      "episode_reviews"}  # fmt: skip
    assert all(cls.__table__ is tables.METADATA.tables[cls.__table__.name] for cls in CLASSES)


@pytest.mark.parametrize("cls", CLASSES, ids=lambda cls: cls.__name__)
def test_annotations_name_every_column_and_nothing_else(cls: type) -> None:
    mapper = inspect(cls)
    columns = {column.key for column in cls.__table__.columns}  # type: ignore[attr-defined]
    relationships = set(mapper.relationships.keys())
    # Its own annotations and its mixins' (the snapshot tables share theirs), not Base's.
    annotated = {name for klass in cls.__mro__ if klass not in episode_models.Base.__mro__
                 for name in vars(klass).get("__annotations__", {})}  # fmt: skip
    assert annotated == columns | relationships
    assert {prop.key for prop in mapper.column_attrs} == columns
