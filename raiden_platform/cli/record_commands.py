"""`raiden record`, `raiden recover`, `raiden register`: recording on the rig, and catching up
after a crash or a database outage."""

from __future__ import annotations

import logging
import signal
import sys
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Annotated

import typer
from rich.prompt import Prompt
from sqlalchemy.orm import Session, sessionmaker

from raiden_platform import __version__
from raiden_platform.cli.devices_commands import RigOption
from raiden_platform.cli.output import info, stdout, table
from raiden_platform.cli.state import CliState
from raiden_platform.cli.terminal_keys import key_reader
from raiden_platform.db import catalog
from raiden_platform.db.engine import session_scope
from raiden_platform.db.states import Verdict
from raiden_platform.errors import EmergencyStop, RaidenError, UserError
from raiden_platform.pacing import prepare_for_control_loops
from raiden_platform.recording import registration
from raiden_platform.recording.after_commit import (
    CommittedEpisode,
    RawUploader,
    RecordedEvents,
    not_uploaded,
)
from raiden_platform.recording.controls import (
    EpisodeControls,
    KeyReader,
    OperatorControls,
    ScriptedControls,
    attach_pedal,
)
from raiden_platform.recording.lock import data_dir_lock
from raiden_platform.recording.recovery import recover_all
from raiden_platform.recording.session import RecordingSession
from raiden_platform.recording.upstream_db import UpstreamDatabase
from raiden_platform.recording.upstream_import import import_directory
from raiden_platform.rig import DEFAULT_RIG_FILE, load_rig, resolve_rig_file
from raiden_platform.rig_devices import RigDevices, open_rig
from raiden_platform.storage.configured import store_for

logger = logging.getLogger(__name__)


def _sessions_or_none(cli: CliState) -> sessionmaker[Session] | None:
    try:
        return cli.sessions()
    except RaidenError as exc:
        logger.warning(
            "database unavailable (%s): episodes are saved on disk and can be "
            "registered later with `raiden register`",
            exc,
        )
        return None


def _catch_up(cli: CliState, sessions: sessionmaker[Session] | None) -> None:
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


def _pick(kind: str, names: list[str], given: str | None) -> str:
    if given is not None:
        return given
    if not sys.stdin.isatty():
        raise UserError(f"no --{kind} given and no terminal to ask on")
    choices = [*names, "+ new"]
    for number, name in enumerate(choices, 1):
        stdout.print(f"  {number}. {name}", markup=False)
    answer = Prompt.ask(f"{kind} (number or name)", console=stdout)
    if answer.isdigit() and 1 <= int(answer) <= len(choices):
        answer = choices[int(answer) - 1]
    if answer == "+ new":
        answer = Prompt.ask(f"new {kind} name", console=stdout)
    return answer


def _resolve_task_teacher(sessions: sessionmaker[Session] | None, task: str | None,
                          teacher: str | None) -> tuple[str, str, str]:  # fmt: skip
    if sessions is None:
        if task is None or teacher is None:
            raise UserError("the database is unavailable: give --task and --teacher")
        return task, "", teacher
    with session_scope(sessions) as session:
        task = _pick("task", [t.name for t in catalog.list_tasks(session)], task)
        teacher = _pick("teacher", [t.name for t in catalog.list_teachers(session)], teacher)
        known_tasks = {t.name: t for t in catalog.list_tasks(session)}
        if task not in known_tasks and sys.stdin.isatty() and typer.confirm(f"add task {task!r}?"):
            catalog.add_task(session, task, Prompt.ask("instruction", console=stdout))
        found = catalog.get_task(session, task)
        if teacher not in {t.name for t in catalog.list_teachers(session)} and (
            sys.stdin.isatty() and typer.confirm(f"add teacher {teacher!r}?")
        ):
            catalog.add_teacher(session, teacher)
        catalog.get_teacher(session, teacher)
        return found.name, found.instruction, teacher


#: On a simulated rig these keys press the simulated leaders' handle buttons, so the whole
#: button path (handle report -> CAN -> driver -> controls) runs as on a real rig.
SIM_BUTTON_KEYS = {"t": "top", "b": "bottom"}


def _with_sim_buttons(keys: KeyReader | None, devices: RigDevices) -> KeyReader | None:
    simulator = devices.simulator
    if keys is None or simulator is None:
        return keys

    def read(timeout_s: float) -> str | None:
        key = keys(timeout_s)
        if key is not None and key in SIM_BUTTON_KEYS:
            simulator.press(SIM_BUTTON_KEYS[key], duration_s=0.2)
            return None
        return key

    return read


def record_command(
    ctx: typer.Context,
    rig: RigOption = DEFAULT_RIG_FILE,
    task: Annotated[str | None, typer.Option("--task", "-t", help="Task name.")] = None,
    teacher: Annotated[str | None, typer.Option("--teacher", "-u", help="Teacher.")] = None,
    episodes: Annotated[int | None, typer.Option("--episodes", "-n", min=1,
                        help="Record N episodes without asking (non-interactive).")] = None,
    duration: Annotated[float, typer.Option("--duration", "-d", min=0.5,
                        help="Seconds per episode (non-interactive).")] = 10.0,
    verdict: Annotated[Verdict, typer.Option("--verdict", help="Verdict of every episode "
                       "(non-interactive).")] = Verdict.PENDING,
    upload: Annotated[bool | None, typer.Option("--upload/--no-upload", help="Upload each raw "
                      "episode in the background as soon as it commits (default: when an S3 "
                      "bucket is configured, so workers need not share this disk).")] = None,
) -> None:  # fmt: skip
    """Record episodes on the rig. Interactive by default (handle buttons, the rig's foot
    pedal or keys: Enter starts/stops, s/f/p give the verdict, q quits, e is a soft e-stop
    (followers hold, then go home; the session ends); the bottom button while recording
    stops the episode as a failure; on the simulated rig t and b press the simulated
    handle's top and bottom buttons); with --episodes it runs unattended. At the end the
    followers go home before their motors are switched off."""
    cli: CliState = ctx.obj
    config = load_rig(resolve_rig_file(rig))
    data_dir = cli.settings.data_dir
    with data_dir_lock(data_dir):
        sessions = _sessions_or_none(cli)
        task_name, instruction, teacher_name = _resolve_task_teacher(sessions, task, teacher)
        _catch_up(cli, sessions)
        info(
            f"opening rig {config.name!r} ({len(config.arms)} arms, "
            f"{len(config.cameras)} cameras)..."
        )
        with _sigterm_as_ctrl_c(), open_rig(config) as devices, key_reader() as keys, \
                ExitStack() as inputs:  # fmt: skip
            prepare_for_control_loops()
            session = RecordingSession(devices, data_dir, sessions, task=task_name,
                                       instruction=instruction, teacher=teacher_name,
                                       on_event=info)  # fmt: skip
            controls: EpisodeControls
            if episodes is not None:
                controls = ScriptedControls(episodes, duration, verdict)
            else:
                controls = OperatorControls(
                    devices.handle_buttons, _with_sim_buttons(keys, devices), on_prompt=info
                )
                inputs.enter_context(attach_pedal(controls, config.pedal))
            events = RecordedEvents()
            uploader = _raw_uploader(cli, sessions, events, upload)
            session.after_commit.append(uploader.submit if uploader else events.submit)
            if uploader is not None and sessions is not None:
                left = not_uploaded(sessions, data_dir)
                if left:
                    info(f"uploading {len(left)} raw episode(s) an earlier session did not")
                for item in left:
                    uploader.submit(item)
            try:
                outcomes = session.run(controls)
            except KeyboardInterrupt:
                info("interrupted: an episode being recorded is kept as incomplete")
                outcomes = session.outcomes
            finally:
                _finish(uploader, events)
    rows = [(f"{o.task}/{o.index:04d}", str(o.episode_id)[:8], o.verdict.value,
             "yes" if o.complete else "NO", o.robot_samples,
             " ".join(f"{k}:{v}" for k, v in o.camera_frames.items()),
             "yes" if o.registered else "no")
            for o in outcomes]  # fmt: skip
    stdout.print(table(f"Recorded into {data_dir}", ["episode", "id", "verdict", "complete",
                                                     "robot samples", "camera frames",
                                                     "in database"], rows))  # fmt: skip
    if isinstance(session.failure, EmergencyStop):
        # Not a fault, but not a normal end either: a script running the session should know.
        info("session ended by the soft e-stop: the followers held, then went home")
        raise typer.Exit(1)
    if session.failure is not None:
        raise UserError(f"recording stopped: {session.failure}")


def _raw_uploader(cli: CliState, sessions: sessionmaker[Session] | None, events: RecordedEvents,
                  upload: bool | None) -> RawUploader | None:  # fmt: skip
    """The background upload of each committed raw episode (by default when a bucket is set,
    so workers need not share this disk), which then sends its event; None: no upload."""
    settings = cli.settings
    if not (upload if upload is not None else settings.s3_bucket is not None):
        return None
    store = store_for(settings)
    # The event follows the upload, so the worker it wakes finds the raw episode.
    return RawUploader(store, settings.s3_prefix, sessions, then=events.submit)


def _finish(uploader: RawUploader | None, events: RecordedEvents) -> None:
    if uploader is not None:
        info("finishing uploads...")
        if not uploader.close():
            info("uploads still running were left; the next `raiden record` sends them")
    events.close()


@contextmanager
def _sigterm_as_ctrl_c() -> Iterator[None]:
    """SIGTERM (kill, systemd, docker stop) stops a session as Ctrl-C does: the episode being
    recorded is kept as incomplete and the followers go home. Left at its default, it would end
    the process at once, and the followers' motors, no longer commanded, would let go."""

    def stop(signum: int, frame: object) -> None:
        raise KeyboardInterrupt("stopped by SIGTERM")

    previous = signal.signal(signal.SIGTERM, stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def recover_command(ctx: typer.Context) -> None:
    """Find episodes a crash left incomplete, keep what they hold, move them to quarantine."""
    cli: CliState = ctx.obj
    data_dir = cli.settings.data_dir
    with data_dir_lock(data_dir):
        sessions = _sessions_or_none(cli)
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
) -> None:  # fmt: skip
    """Register committed episodes that were saved while the database was unreachable, or
    (with --import) episodes recorded by the upstream toolkit."""
    cli: CliState = ctx.obj
    data_dir = cli.settings.data_dir
    sessions = cli.sessions()
    if import_dir is not None:
        database = UpstreamDatabase(upstream_db) if upstream_db is not None else None
        _import_upstream(sessions, import_dir, data_dir, teacher, cli.settings.rig, database,
                         reference_camera)  # fmt: skip
        return
    pending = registration.unregistered_episodes(sessions, data_dir)
    for directory, state in pending:
        registration.register_found(sessions, data_dir, directory, state)
        info(f"registered {directory.relative_to(data_dir)}")
    if not pending:
        info("every committed episode is already registered")


def _import_upstream(sessions: sessionmaker[Session], root: Path, data_dir: Path,
                     teacher: str, rig: str, database: UpstreamDatabase | None,
                     reference_camera: str | None) -> None:  # fmt: skip
    if not root.is_dir():
        raise UserError(f"{root} is not a directory of upstream episodes (<task>/<NNNN>/)")
    imported = import_directory(sessions, root, data_dir, teacher, rig, upstream_db=database,
                                reference_camera=reference_camera)  # fmt: skip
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
        raise UserError(f"{len(refused)} of {len(imported)} episodes refused: {refused[0].reason}")


def register(app: typer.Typer) -> None:
    app.command("record")(record_command)
    app.command("recover")(recover_command)
    app.command("register")(register_command)
