"""`raiden view`: one processed episode in Rerun."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Annotated

import typer

from raiden_platform.cli import view_fetch
from raiden_platform.cli.output import info
from raiden_platform.cli.state import CliState
from raiden_platform.db import episodes
from raiden_platform.db.engine import session_scope
from raiden_platform.db.states import RecordingState
from raiden_platform.errors import UserError


def view_command(
    ctx: typer.Context,
    episode: Annotated[
        str, typer.Argument(help="Episode UUID, a unique UUID prefix, or TASK/INDEX.")
    ],
    save: Annotated[
        Path | None, typer.Option("--save", help="Write a .rrd file instead of opening a viewer.")
    ] = None,
    web: Annotated[
        bool, typer.Option("--web", help="Serve Rerun's web viewer (port 9090) until Ctrl-C.")
    ] = False,
    port: Annotated[int, typer.Option("--port", help="Port of the web viewer.")] = 9090,
) -> None:
    """Open a processed episode in Rerun: colour and metric depth per camera on two timelines
    (grid frame, capture time), intrinsics as pinholes, joints as plots, and camera and
    end-effector poses where the episode has them. Files not in the data dir are fetched
    from the object store."""
    if save is not None and save.suffix != ".rrd":
        raise UserError(f"--save {save}: the file name must end in .rrd")
    cli: CliState = ctx.obj
    data_dir = cli.settings.data_dir
    with session_scope(cli.sessions()) as session:
        found = episodes.resolve_episode(session, episode)
        label = f"{found.task.name}/{found.episode_index:04d}"
        processed = found.processed_path
        episode_id = str(found.id)
        recording = found.recording_state
        keys = view_fetch.stored_keys(session, found.id)
    if processed is None and not keys:
        if recording is not RecordingState.RECORDED:  # never processed: no advice to process
            raise UserError(f"episode {label} is {recording.value}: it has no processed files "
                            "to view (only recorded episodes are processed)")  # fmt: skip
        raise UserError(f"episode {label} has not been processed: run `raiden process {label}`")
    directory = (data_dir / processed).resolve() if processed else None
    local = (
        directory is not None
        and directory.is_relative_to(data_dir.resolve())
        and (directory / "lowdim.npz").is_file()
    )
    from raiden_platform.viewer import record_episode

    if web:
        info(f"{label} in Rerun's web viewer at http://127.0.0.1:{port} (Ctrl-C stops it)")
    with tempfile.TemporaryDirectory(prefix="raiden-view-") as scratch:
        if not local:  # not in this data dir: from the object store
            directory = view_fetch.fetch_processed(cli.settings, keys, label, Path(scratch))
        assert directory is not None
        rows = record_episode(directory, episode_id, save=save, web=web, web_port=port)
        if web:
            _serve_until_interrupted()
    if save is not None:
        info(f"saved {label} to {save} ({sum(rows.values())} rows, {len(rows)} entities)")


def _serve_until_interrupted() -> None:
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass


def register(app: typer.Typer) -> None:
    app.command("view")(view_command)
