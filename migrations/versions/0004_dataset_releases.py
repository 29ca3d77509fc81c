"""Dataset releases: datasets, their releases, the episodes of each release, and two views.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-17
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0004"
down_revision: str | None = "0003"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def _ts(name: str, nullable: bool = False) -> sa.Column[sa.DateTime]:
    return sa.Column(name, sa.DateTime(timezone=True), nullable=nullable)


# Which releases contain an episode: `SELECT * FROM episode_releases WHERE episode_id = ...`.
EPISODE_RELEASES_VIEW = """
CREATE VIEW episode_releases AS
SELECT
    re.episode_id AS episode_id,
    t.name AS task,
    e.episode_index AS episode_index,
    d.name AS dataset,
    r.version AS version,
    r.state AS state,
    r.format AS format,
    re.position AS position,
    re.conversion_key AS conversion_key,
    re.row_from AS row_from,
    re.row_to AS row_to,
    r.uri AS uri,
    r.published_at AS published_at
FROM dataset_release_episodes re
JOIN dataset_releases r ON r.id = re.release_id
JOIN datasets d ON d.id = r.dataset_id
JOIN episodes e ON e.id = re.episode_id
JOIN tasks t ON t.id = e.task_id
"""

# What changed from each release to the next version of the same dataset: episodes added,
# removed, or kept with another conversion. Any two versions: `raiden dataset diff`.
RELEASE_CHANGES_VIEW = """
CREATE VIEW release_changes AS
SELECT d.name AS dataset, rb.version AS version, ra.version AS previous_version,
       'added' AS change, b.episode_id AS episode_id,
       NULL AS previous_conversion_key, b.conversion_key AS conversion_key
FROM dataset_releases rb
JOIN datasets d ON d.id = rb.dataset_id
JOIN dataset_releases ra ON ra.dataset_id = rb.dataset_id AND ra.version = rb.version - 1
JOIN dataset_release_episodes b ON b.release_id = rb.id
WHERE NOT EXISTS (SELECT 1 FROM dataset_release_episodes a
                  WHERE a.release_id = ra.id AND a.episode_id = b.episode_id)
UNION ALL
SELECT d.name, rb.version, ra.version, 'removed', a.episode_id, a.conversion_key, NULL
FROM dataset_releases rb
JOIN datasets d ON d.id = rb.dataset_id
JOIN dataset_releases ra ON ra.dataset_id = rb.dataset_id AND ra.version = rb.version - 1
JOIN dataset_release_episodes a ON a.release_id = ra.id
WHERE NOT EXISTS (SELECT 1 FROM dataset_release_episodes b
                  WHERE b.release_id = rb.id AND b.episode_id = a.episode_id)
UNION ALL
SELECT d.name, rb.version, ra.version, 'reconverted', b.episode_id, a.conversion_key,
       b.conversion_key
FROM dataset_releases rb
JOIN datasets d ON d.id = rb.dataset_id
JOIN dataset_releases ra ON ra.dataset_id = rb.dataset_id AND ra.version = rb.version - 1
JOIN dataset_release_episodes b ON b.release_id = rb.id
JOIN dataset_release_episodes a ON a.release_id = ra.id AND a.episode_id = b.episode_id
WHERE a.conversion_key <> b.conversion_key
"""


def upgrade() -> None:
    op.create_table(
        "datasets",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(64), nullable=False),
        sa.Column("description", sa.Text(), nullable=False),
        sa.Column("selection", sa.JSON(), nullable=False),
        sa.Column("export_options", sa.JSON(), nullable=False),
        _ts("created_at"),
        _ts("updated_at"),
        sa.PrimaryKeyConstraint("id", name="pk_datasets"),
        sa.UniqueConstraint("name", name="uq_datasets_name"),
    )
    op.create_table(
        "dataset_releases",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("dataset_id", sa.Integer(), nullable=False),
        sa.Column("version", sa.Integer(), nullable=False),
        sa.Column("state", sa.String(16), nullable=False),
        sa.Column("format", sa.String(16), nullable=False),
        sa.Column("converter_version", sa.String(32), nullable=False),
        sa.Column("content_key", sa.String(64), nullable=False),
        sa.Column("parameters", sa.JSON(), nullable=False),
        sa.Column("uri", sa.String(1024), nullable=True),
        sa.Column("manifest_sha256", sa.String(64), nullable=True),
        sa.Column("episode_count", sa.Integer(), nullable=False),
        sa.Column("frame_count", sa.BigInteger(), nullable=False),
        sa.Column("size_bytes", sa.BigInteger(), nullable=True),
        sa.Column("max_time_error_ns", sa.BigInteger(), nullable=True),
        sa.Column("filled_rows", sa.Integer(), nullable=True),
        sa.Column("error", sa.Text(), nullable=True),
        sa.Column("flow_run_id", sa.String(64), nullable=True),
        _ts("created_at"),
        _ts("published_at", nullable=True),
        sa.ForeignKeyConstraint(
            ["dataset_id"],
            ["datasets.id"],
            name="fk_dataset_releases_dataset_id_datasets",
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name="pk_dataset_releases"),
        sa.UniqueConstraint("dataset_id", "version", name="uq_dataset_releases_dataset_id_version"),
    )
    op.create_index(
        "ix_dataset_releases_dataset_id_content_key",
        "dataset_releases",
        ["dataset_id", "content_key"],
    )
    op.create_table(
        "dataset_release_episodes",
        sa.Column("release_id", sa.Integer(), nullable=False),
        sa.Column("position", sa.Integer(), nullable=False),
        sa.Column("episode_id", sa.String(36), nullable=False),
        sa.Column("conversion_key", sa.String(64), nullable=False),
        sa.Column("export_key", sa.String(64), nullable=False),
        sa.Column("row_from", sa.BigInteger(), nullable=True),
        sa.Column("row_to", sa.BigInteger(), nullable=True),
        sa.Column("source_frames", sa.Integer(), nullable=True),
        sa.ForeignKeyConstraint(
            ["release_id"],
            ["dataset_releases.id"],
            name="fk_dataset_release_episodes_release_id_dataset_releases",
            ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["episode_id"],
            ["episodes.id"],
            name="fk_dataset_release_episodes_episode_id_episodes",
        ),
        sa.PrimaryKeyConstraint("release_id", "position", name="pk_dataset_release_episodes"),
        sa.UniqueConstraint(
            "release_id", "episode_id", name="uq_dataset_release_episodes_release_id_episode_id"
        ),
    )
    op.create_index(
        "ix_dataset_release_episodes_episode_id", "dataset_release_episodes", ["episode_id"]
    )
    op.execute(EPISODE_RELEASES_VIEW)
    op.execute(RELEASE_CHANGES_VIEW)


def downgrade() -> None:
    op.execute("DROP VIEW release_changes")
    op.execute("DROP VIEW episode_releases")
    op.drop_table("dataset_release_episodes")
    op.drop_table("dataset_releases")
    op.drop_table("datasets")
