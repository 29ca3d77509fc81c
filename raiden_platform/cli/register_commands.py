"""`raiden recover` and `raiden register`: catching up after a crash or a database outage,
and importing episodes recorded by the upstream toolkit."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Annotated

import typer
from sqlalchemy.orm import Session, sessionmaker

from raiden_platform import __version__
from raiden_platform.cli.output import error_line, info, stdout, table
from raiden_platform.cli.state import CliState
from raiden_platform.errors import RaidenError, UserError
from raiden_platform.recording import registration
from raiden_platform.recording.after_commit import CommittedEpisode, RecordedEvents
from raiden_platform.recording.lock import data_dir_lock
from raiden_platform.recording.recovery import recover_all
from raiden_platform.recording.upstream_db import UpstreamDatabase
from raiden_platform.recording.upstream_import import import_directory

logger = logging.getLogger(__name__)


def sessions_or_none(cli: CliState) -> sessionmaker[Session] | None:
    try:
        return cli.sessions()
    except RaidenError as exc:
        logger.warning(
            "database unavailable (%s): episodes are saved on disk and can be "
            "registered later with `raiden register`",
            exc,
        )
        return None


def catch_up(cli: CliState, sessions: sessionmaker[Session] | None) -> None:
    data_dir = cli.settings.data_dir
    for recovered in recover_all(data_dir, __version__):
        info(
            f"recovered incomplete episode {recovered.task}/{recovered.index:04d} "
            f"({recovered.robot_seconds:.1f} s of joints) -> {recovered.quarantine_dir}"
        )
        if sessions is not None:
            registration.record_recovered(sessions, data_dir, recovered)
    if sessions is not None:
        for directory, state in registration.unregistered_episodes(sessions, data_dir):
            registration.register_found(sessions, data_dir, directory, state)
            info(f"registered {directory.relative_to(data_dir)} (saved while the DB was away)")


def recover_command(ctx: typer.Context) -> None:
    """Find episodes a crash left incomplete, keep what they hold, move them to quarantine."""
    cli: CliState = ctx.obj
    data_dir = cli.settings.data_dir
    with data_dir_lock(data_dir):
        sessions = sessions_or_none(cli)
        recovered = recover_all(data_dir, __version__)
        for item in recovered:
            if sessions is not None:
                registration.record_recovered(sessions, data_dir, item)
    if not recovered:
        info(f"no incomplete episodes under {data_dir / 'raw'}")
        return
    stdout.print(table("Recovered", ["episode", "id", "joint seconds", "reason", "kept in"], [
        (f"{r.task}/{r.index:04d}", str(r.episode_id)[:8], f"{r.robot_seconds:.1f}", r.reason,
         str(r.quarantine_dir)) for r in recovered]))  # fmt: skip


def register_command(
    ctx: typer.Context,
    import_dir: Annotated[Path | None, typer.Option("--import", help="Register episodes "
                          "recorded by the upstream toolkit under DIR/<task>/<NNNN>/, "
                          "without modifying their files.")] = None,
    teacher: Annotated[str, typer.Option("--teacher", help="Teacher for imported episodes "
                       "(upstream metadata does not name one).")] = "imported",
    upstream_db: Annotated[Path | None, typer.Option("--upstream-db", help="The upstream "
                           "toolkit's database directory (~/.config/raiden/db): verdict, "
                           "teacher and task instruction of each imported episode.")] = None,
    reference_camera: Annotated[str | None, typer.Option("--reference-camera", help="The "
                                "camera whose clock the imported robot data is on (default: "
                                "upstream's rule, the first ZED, else the first bag).")] = None,
    as_task: Annotated[str | None, typer.Option("--as-task", help="Import every episode "
                       "under this task name (indices kept), e.g. when its own task/index "
                       "is taken here.")] = None,
) -> None:  # fmt: skip
    """Register committed episodes that were saved while the database was unreachable, or
    (with --import) episodes recorded by the upstream toolkit."""
    cli: CliState = ctx.obj
    data_dir = cli.settings.data_dir
    sessions = cli.sessions()
    if import_dir is not None:
        database = UpstreamDatabase(upstream_db) if upstream_db is not None else None
        _import_upstream(sessions, import_dir, data_dir, teacher, cli.settings.rig, database,
                         reference_camera, as_task)  # fmt: skip
        return
    pending = registration.unregistered_episodes(sessions, data_dir)
    if not pending:
        info("every committed episode is already registered")
        return
    # Every unknown name at once, not one per run; the episodes whose names exist go in.
    unknown = registration.unknown_names(sessions, pending)
    for directory, state in pending:
        if directory not in unknown:
            registration.register_found(sessions, data_dir, directory, state)
            info(f"registered {directory.relative_to(data_dir)}")
    if unknown:
        names = sorted({name for missing in unknown.values() for name in missing})
        raise UserError(f"{len(unknown)} of {len(pending)} episodes not registered: unknown "
                        f"{', '.join(names)}: add them with `raiden task add` / `raiden "
                        "teacher add`, then run `raiden register` again")  # fmt: skip


def _import_upstream(sessions: sessionmaker[Session], root: Path, data_dir: Path,
                     teacher: str, rig: str, database: UpstreamDatabase | None,
                     reference_camera: str | None, as_task: str | None) -> None:  # fmt: skip
    if not root.is_dir():
        raise UserError(f"{root} is not a directory of upstream episodes (<task>/<NNNN>/)")
    imported = import_directory(sessions, root, data_dir, teacher, rig, upstream_db=database,
                                reference_camera=reference_camera, as_task=as_task)  # fmt: skip
    # Wakes the served processing flow, as a recording does. Not uploaded: an imported
    # episode's files stay in its source directory (after_commit.imported).
    events = RecordedEvents()
    for i in imported:
        if i.outcome == "imported" and i.episode_id is not None:
            events.submit(CommittedEpisode(i.episode_id, i.task, i.index, rig, i.directory))
    events.close()
    if not imported:
        info(f"no upstream episodes (<task>/<NNNN>/metadata.json) under {root}")
        return
    shown = {"imported": "yes", "already": "already", "failed": "failed", "refused": "refused"}
    rows = [(f"{i.task}/{i.index:04d}", str(i.episode_id)[:8] if i.episode_id else "-",
             shown[i.outcome], i.reason or "; ".join(i.warnings) or "-")
            for i in imported]  # fmt: skip
    stdout.print(table(f"Imported from {root}", ["episode", "id", "new", "reason"],
                       rows))  # fmt: skip
    refused = [i for i in imported if i.outcome == "refused"]
    if refused:
        advice = ""
        if any("already taken" in (i.reason or "") for i in refused):
            advice = ("; import them under another task name with `--as-task NAME`, or leave "
                      f"them out of {root}; nothing of them was registered")  # fmt: skip
        raise UserError(f"{len(refused)} of {len(imported)} episodes refused: "
                        f"{refused[0].reason}{advice}")  # fmt: skip
    failed = [i for i in imported if i.outcome == "failed"]
    if failed:
        # Registered, so `raiden status` lists them with the reason, but they cannot convert.
        first = failed[0]
        error_line(f"{len(failed)} of {len(imported)} episodes registered as failed (cannot "
                   f"convert): {first.task}/{first.index:04d}: {first.reason}; `raiden "
                   "status` lists them with the reason")  # fmt: skip
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    app.command("recover")(recover_command)
    app.command("register")(register_command)
