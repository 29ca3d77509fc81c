"""The SHA-256 of each release episode's part manifest (`manifest.json` of the part the
release was written from), so a later build trusts a published episode's frames only while
the part it now joins is that very part: one re-exported under the same export key (with
`verify=False`, say) is decoded again. Nullable: rows recorded before this revision have no
hash, and their positions are not trusted.

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-18
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0006"
down_revision: str | None = "0005"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


# Plain ALTER TABLE on both backends (SQLite >= 3.35 drops a column in place): a batch
# copy of the table would reflect it, and the views over it, for nothing.
def upgrade() -> None:
    op.add_column(
        "dataset_release_episodes",
        sa.Column("part_manifest_sha256", sa.String(64), nullable=True),
    )


def downgrade() -> None:
    op.drop_column("dataset_release_episodes", "part_manifest_sha256")
