"""`raiden demo`: the main job on the simulated rig, in one command: record episodes, process
them with the Prefect flow (in this process), and show where everything went."""

from __future__ import annotations

import contextlib
import shlex
from pathlib import Path
from typing import Annotated

import typer
from sqlalchemy.engine import URL

from raiden_platform.cli.output import info
from raiden_platform.cli.processing_view import (
    describe_api,
    prepare_prefect_environment,
    print_outcome,
    progress_bars,
)
from raiden_platform.cli.state import CliState
from raiden_platform.db import catalog, migrate
from raiden_platform.db.engine import describe, make_session_factory, session_scope
from raiden_platform.db.episodes import set_recording_state
from raiden_platform.db.states import RecordingState, Verdict
from raiden_platform.errors import AlreadyExistsError, UserError
from raiden_platform.pacing import prepare_for_control_loops
from raiden_platform.recording.controls import ScriptedControls
from raiden_platform.recording.lock import data_dir_lock
from raiden_platform.recording.session import RecordingSession
from raiden_platform.recording.stalled_takes import Retakes
from raiden_platform.rig import DEFAULT_RIG_FILE, load_rig, resolve_rig_file
from raiden_platform.rig_devices import open_rig
from raiden_platform.storage.configured import LOCAL_STORE_DIR

DEMO_TASK = "demo_pick_place"
DEMO_INSTRUCTION = "pick up the cube and place it in the bowl"
DEMO_TEACHER = "sim-operator"


def demo_command(
    ctx: typer.Context,
    episodes: Annotated[int, typer.Option("--episodes", "-n", min=1,
                        help="Episodes to record.")] = 3,
    duration: Annotated[float, typer.Option("--duration", "-d", min=0.5,
                        help="Seconds per episode.")] = 4.0,
    rig: Annotated[Path, typer.Option("--rig", "-r", help="The simulated rig's config file.")
                   ] = DEFAULT_RIG_FILE,
) -> None:  # fmt: skip
    """Set up the database, record episodes on the simulated rig, process them (convert,
    align, validate, upload to the object store) and show their status."""
    cli: CliState = ctx.obj
    engine = cli.engine(create=True)
    migrate.upgrade(engine)
    info(f"[1/4] database {describe(engine)} at schema {migrate.current_revision(engine)}")
    sessions = make_session_factory(engine)
    with session_scope(sessions) as db:
        with contextlib.suppress(AlreadyExistsError):  # a second demo run reuses them
            catalog.add_task(db, DEMO_TASK, DEMO_INSTRUCTION)
        with contextlib.suppress(AlreadyExistsError):
            catalog.add_teacher(db, DEMO_TEACHER)
    config = load_rig(resolve_rig_file(rig))
    info(
        f"[2/4] recording {episodes} episodes of {duration:g} s on rig {config.name!r} "
        f"({len(config.arms)} arms, {len(config.cameras)} cameras)"
    )
    data_dir = cli.settings.data_dir
    thresholds = cli.settings.validation
    controls = ScriptedControls(episodes, duration, Verdict.SUCCESS)
    # A take a stall of the machine spoiled is recorded again (recording/stalled_takes.py).
    retakes = Retakes(thresholds.max_robot_gap_ms, thresholds.max_dropped_frames_per_camera,
                      limit=max(2, episodes), add_take=controls.add_episode,
                      on_event=info)  # fmt: skip
    with data_dir_lock(data_dir), open_rig(config) as devices:
        prepare_for_control_loops()
        session = RecordingSession(devices, data_dir, sessions, task=DEMO_TASK,
                                   instruction=DEMO_INSTRUCTION, teacher=DEMO_TEACHER,
                                   on_event=info)  # fmt: skip
        session.after_commit.append(retakes)
        outcomes = session.run(controls)
    if session.failure is not None:
        raise UserError(f"the demo recording stopped: {session.failure}")
    spoiled = {take.episode_id for take in retakes.stalled}
    with session_scope(sessions) as db:
        for episode_id in spoiled:  # kept on disk and in the database, never processed
            set_recording_state(db, episode_id, RecordingState.DISCARDED)
    recorded = [o.episode_id for o in outcomes if o.registered and o.episode_id not in spoiled]
    prepare_prefect_environment(cli.config_file, quiet_console=True)
    info(f"[3/4] processing {len(recorded)} episodes with {describe_api()}")
    from flows.process_episode import process_episode

    with progress_bars():
        for episode_id in recorded:
            process_episode(str(episode_id), return_state=True)
    info("[4/4] status:")
    print_outcome(sessions, recorded)
    settings = cli.settings
    store = object_store_description(settings.s3_bucket, settings.s3_prefix, data_dir)
    info(f"raw episodes:       {data_dir / 'raw' / DEMO_TASK}")
    info(f"processed episodes: {data_dir / 'processed' / DEMO_TASK}")
    info(f"object store:       {store}")
    info(f"database:           {describe(engine)}  (try: raiden status)")
    info(f"query by hand: {query_hint(engine.url)}")


def query_hint(url: URL) -> str:
    """The command that opens this very database on the `episode_status` view (no password:
    psql asks for it, or reads ~/.pgpass)."""
    query = '"select * from episode_status"'
    if url.get_backend_name() == "sqlite":
        return f"sqlite3 {shlex.quote(str(url.database))} {query}"
    if url.get_backend_name() == "postgresql":
        plain = URL.create("postgresql", username=url.username, host=url.host, port=url.port,
                           database=url.database)  # fmt: skip
        return f"psql {shlex.quote(plain.render_as_string(hide_password=False))} -c {query}"
    return f"select * from episode_status  (on {url.render_as_string(hide_password=True)})"


def object_store_description(bucket: str | None, prefix: str, data_dir: Path) -> str:
    if bucket is None:
        return f"{data_dir / LOCAL_STORE_DIR}/{prefix}/  (set RAIDEN_S3_BUCKET for S3)"
    return f"s3://{bucket}/{prefix}/"


def register(app: typer.Typer) -> None:
    app.command("demo")(demo_command)
