"""`raiden show EPISODE`: one episode in full, from the database: every field, its files,
the latest validation checks, its processing runs (with Prefect flow-run ids), its review
history and where its data is (raw and processed directories, the object store)."""

from __future__ import annotations

import enum
from datetime import datetime
from pathlib import Path
from typing import Annotated, Any

import typer

from raiden_platform import episode_ref
from raiden_platform.cli.output import print_json, stdout, table, when
from raiden_platform.cli.state import CliState
from raiden_platform.db import episode_detail, episodes
from raiden_platform.db.engine import session_scope

EpisodeArgument = Annotated[str, typer.Argument(metavar="EPISODE", help=episode_ref.HELP)]


def _plain(value: Any) -> Any:
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, datetime):
        return when(value)
    if isinstance(value, list):
        return ", ".join(str(v) for v in value) if value else None
    return value


def _json(value: Any) -> Any:
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, datetime):
        return value.isoformat()
    return (
        value if isinstance(value, (int, float, str, bool, list, dict, type(None))) else str(value)
    )


def show_command(
    ctx: typer.Context,
    episode: EpisodeArgument,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON for scripts.")] = False,
) -> None:
    """Show one episode in full: every field, its files, the latest checks, its processing
    runs with their Prefect flow-run ids, its review history and where its data is."""
    cli: CliState = ctx.obj
    data_dir = cli.settings.data_dir
    with session_scope(cli.sessions()) as session:
        detail = episode_detail.episode_detail(session, episodes.resolve_episode(session, episode))
        fields = detail.fields()
        files = [(f.kind.value, f.relative_path, f.bytes, f.sha256[:12], f.s3_key)
                 for f in detail.files]  # fmt: skip
        checks = [(c.name, "yes" if c.passed else "NO", c.severity, c.measured_value,
                   c.threshold, c.message) for c in detail.checks]  # fmt: skip
        runs = [(r.stage, r.outcome, r.flow_run_id, when(r.started_at), when(r.finished_at),
                 r.converter_version, r.error) for r in detail.runs]  # fmt: skip
        reviews = [(when(r.created_at), r.reviewer, r.field, r.old_value, r.new_value)
                   for r in detail.reviews]  # fmt: skip
    e = detail.episode
    locations = {
        "raw": str(data_dir / e.raw_path),
        "processed": str(data_dir / e.processed_path) if e.processed_path else None,
        "object store": e.s3_uri,
    }
    if as_json:
        print_json({
            "fields": {k: _json(v) for k, v in fields.items()},
            "locations": locations,
            "files": [dict(zip(["kind", "path", "bytes", "sha256", "s3_key"], f, strict=True))
                      for f in files],
            "checks": [dict(zip(["name", "passed", "severity", "measured", "threshold",
                                 "message"], c, strict=True)) for c in checks],
            "runs": [dict(zip(["stage", "outcome", "flow_run_id", "started", "finished",
                               "converter", "error"], r, strict=True)) for r in runs],
            "reviews": [dict(zip(["at", "reviewer", "field", "old", "new"], r, strict=True))
                        for r in reviews],
        })  # fmt: skip
        return
    label = f"{e.task.name}/{e.episode_index:04d}"
    stdout.print(table(f"Episode {label} ({e.id})", ["field", "value"],
                       [(k, _plain(v)) for k, v in fields.items()]))  # fmt: skip
    stdout.print(table("Locations", ["where", "path"], [
        (k, v + ("" if Path(v).exists() else " (not on this machine)") if k != "object store"
         and v else v) for k, v in locations.items()]))  # fmt: skip
    stdout.print(table(f"Files ({len(files)})", ["kind", "path", "bytes", "sha256", "s3 key"],
                       files))  # fmt: skip
    if checks:
        rows = [(*c[:3], _number(c[3]), _number(c[4]), c[5]) for c in checks]
        stdout.print(table("Checks (latest validation)", ["check", "passed", "severity",
                                                          "measured", "threshold", "message"],
                           rows))  # fmt: skip
    stdout.print(table(f"Processing runs ({len(runs)})", ["stage", "outcome", "flow run id",
                       "started (UTC)", "finished (UTC)", "converter", "error"], runs))  # fmt: skip
    if reviews:
        stdout.print(table("Review history", ["at (UTC)", "reviewer", "field", "old", "new"],
                           reviews))  # fmt: skip


def _number(value: float | None) -> str | None:
    return None if value is None else f"{value:.4g}"


def register(app: typer.Typer) -> None:
    app.command("show")(show_command)
