"""Review: the exclusion flag, keep-ranges and review revision on episodes, the
`episode_reviews` history (who changed which review field when, old and new value), and an
index on failed validation checks for the console's filter.

Revision ID: 0003
Revises: 0001
Create Date: 2026-12-17
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0003"
down_revision: str | None = "0001"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

# Written out here rather than imported, so this revision never changes under later code.
REVIEW_FIELDS = ("verdict", "note", "excluded", "keep_ranges")


def upgrade() -> None:
    # Plain ADD COLUMN on both backends (SQLite allows it with a constant default), so the
    # episodes table and the views over it are left as they are.
    op.add_column(
        "episodes",
        sa.Column("excluded", sa.Boolean(), nullable=False, server_default=sa.false()),
    )
    op.add_column("episodes", sa.Column("keep_ranges", sa.JSON(), nullable=True))
    op.add_column(
        "episodes",
        sa.Column("review_revision", sa.Integer(), nullable=False, server_default="0"),
    )
    allowed = ", ".join(f"'{f}'" for f in REVIEW_FIELDS)
    op.create_table(
        "episode_reviews",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("episode_id", sa.String(36), nullable=False),
        sa.Column("revision", sa.Integer(), nullable=False),
        sa.Column("field", sa.String(16), nullable=False),
        sa.Column("old_value", sa.Text(), nullable=True),
        sa.Column("new_value", sa.Text(), nullable=True),
        sa.Column("reviewer", sa.String(128), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.CheckConstraint(f"field IN ({allowed})", name="ck_episode_reviews_field"),
        sa.ForeignKeyConstraint(
            ["episode_id"],
            ["episodes.id"],
            name="fk_episode_reviews_episode_id_episodes",
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name="pk_episode_reviews"),
    )
    op.create_index("ix_episode_reviews_episode_id_id", "episode_reviews", ["episode_id", "id"])
    # The console's failed-check filter reads only failed checks.
    op.create_index(
        "ix_validation_checks_failed",
        "validation_checks",
        ["name", "episode_id", "processing_run_id"],
        sqlite_where=sa.text("passed = 0"),  # how SQLAlchemy writes "not passed" there
        postgresql_where=sa.text("NOT passed"),
    )


def downgrade() -> None:
    op.drop_index("ix_validation_checks_failed", table_name="validation_checks")
    op.drop_index("ix_episode_reviews_episode_id_id", table_name="episode_reviews")
    op.drop_table("episode_reviews")
    # SQLite 3.35+ drops a column in place when nothing (index, view, constraint) names it.
    for column in ("review_revision", "keep_ranges", "excluded"):
        op.drop_column("episodes", column)
