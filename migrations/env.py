"""Alembic environment: runs on the engine handed over by raiden_platform.db.migrate."""

from __future__ import annotations

from alembic import context
from sqlalchemy import engine_from_config, pool

from raiden_platform.db.models import Base, use_postgresql

config = context.config
target_metadata = Base.metadata


def run_migrations_online() -> None:
    engine = config.attributes.get("engine")
    if engine is None:
        # Plain `alembic` CLI use: alembic.ini's sqlalchemy.url or -x url=...
        url = context.get_x_argument(as_dictionary=True).get("url")
        section = config.get_section(config.config_ini_section, {})
        if url:
            section["sqlalchemy.url"] = url
        engine = engine_from_config(section, prefix="sqlalchemy.", poolclass=pool.NullPool)
    if engine.dialect.name == "postgresql":
        use_postgresql()  # the models' partial-index WHERE, as make_engine gives it
    with engine.connect() as connection:
        context.configure(
            connection=connection,
            target_metadata=target_metadata,
            render_as_batch=connection.dialect.name == "sqlite",
            compare_type=True,
        )
        with context.begin_transaction():
            context.run_migrations()


if context.is_offline_mode():
    raise SystemExit("offline (--sql) migrations are not supported; run against a database")
run_migrations_online()
