"""Schema migrations through Alembic, driven from code (the CLI and the tests use this).

Checking that a database is current (what every command does) needs no Alembic: the
revisions are read from the scripts' `revision`/`down_revision` lines and the database's
from `alembic_version`. Alembic itself loads only to upgrade or downgrade."""

from __future__ import annotations

import re
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING

from sqlalchemy import inspect, text
from sqlalchemy.engine import Engine

from raiden_platform.errors import SchemaOutOfDateError, UserError

if TYPE_CHECKING:
    from alembic.config import Config

_REVISION_LINE = re.compile(
    r"^(?P<key>revision|down_revision)\s*(?::[^=]+)?=\s*(?P<value>None|['\"][^'\"]*['\"])",
    re.MULTILINE,
)


def migrations_dir() -> Path:
    """The Alembic scripts: bundled in the wheel, or the repository's `migrations/`."""
    bundled = Path(__file__).resolve().parents[1] / "_migrations"
    if bundled.is_dir():
        return bundled
    return Path(__file__).resolve().parents[2] / "migrations"


def _config(engine: Engine | None = None) -> Config:
    from alembic.config import Config

    config = Config()
    config.set_main_option("script_location", str(migrations_dir()))
    if engine is not None:
        config.attributes["engine"] = engine
    return config


@cache
def revisions() -> dict[str, str | None]:
    """Every migration script's revision -> its down_revision."""
    found: dict[str, str | None] = {}
    for script in sorted((migrations_dir() / "versions").glob("*.py")):
        values = {m["key"]: m["value"] for m in _REVISION_LINE.finditer(script.read_text())}
        if "revision" in values:
            down = values.get("down_revision", "None")
            found[values["revision"].strip("'\"")] = None if down == "None" else down.strip("'\"")
    return found


def head_revision() -> str:
    known = revisions()
    heads = set(known) - {down for down in known.values() if down is not None}
    assert len(heads) == 1, f"migrations/ must have one head, not {sorted(heads)}"
    return heads.pop()


def current_revision(engine: Engine) -> str | None:
    with engine.connect() as connection:
        if not inspect(connection).has_table("alembic_version"):
            return None
        value = connection.execute(text("SELECT version_num FROM alembic_version")).scalar()
        return None if value is None else str(value)


def upgrade(engine: Engine, revision: str = "head") -> None:
    from alembic import command
    from alembic.util import CommandError

    try:
        command.upgrade(_config(engine), revision)
    except CommandError as exc:
        raise UserError(f"cannot upgrade to {revision!r}: {exc}") from None


def downgrade(engine: Engine, revision: str) -> None:
    from alembic import command
    from alembic.util import CommandError

    try:
        command.downgrade(_config(engine), revision)
    except CommandError as exc:
        raise UserError(f"cannot downgrade to {revision!r}: {exc}") from None


def require_current(engine: Engine) -> None:
    """Raise SchemaOutOfDateError unless the database is at the code's head revision."""
    current = current_revision(engine)
    head = head_revision()
    if current == head:
        return
    if current is None:
        raise SchemaOutOfDateError("the database has no schema yet: run `raiden db upgrade`")
    if current not in revisions():
        raise SchemaOutOfDateError(
            f"the database is at revision {current}, which this version of raiden does not "
            "know: upgrade raiden-platform"
        )
    raise SchemaOutOfDateError(
        f"the database is at revision {current}, behind {head}: run `raiden db upgrade`"
    )
