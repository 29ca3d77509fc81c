"""Indexes for the console's list sorted by frames or by duration: on the very expressions
`raiden_platform.db.browse` orders by (`coalesce(processed_frame_count, -1)`,
`coalesce(duration_s, -1.0)`, then the id), so a page of the sorted list is an index scan
instead of a sort of every episode.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-18
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0005"
down_revision: str | None = "0004"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

# Written out here rather than imported, so this revision never changes under later code.
# The text must stay the one browse.py's ORDER BY renders, or no backend uses the index.
INDEXES = {
    "ix_episodes_sort_frames": "coalesce(processed_frame_count, -1)",
    "ix_episodes_sort_duration": "coalesce(duration_s, -1.0)",
}


def upgrade() -> None:
    for name, expression in INDEXES.items():
        op.create_index(name, "episodes", [sa.text(expression), "id"])


def downgrade() -> None:
    for name in INDEXES:
        op.drop_index(name, table_name="episodes")
