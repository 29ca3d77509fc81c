"""`raiden record`: recording on the rig (interactive or unattended). `raiden recover` and
`raiden register` are in register_commands."""

from __future__ import annotations

import difflib
import logging
import signal
import sys
import threading
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from typing import Annotated

import typer
from rich.prompt import Prompt
from sqlalchemy.orm import Session, sessionmaker

from raiden_platform.cli.devices_commands import RigOption
from raiden_platform.cli.output import info, stdout, table
from raiden_platform.cli.register_commands import catch_up, sessions_or_none
from raiden_platform.cli.state import CliState
from raiden_platform.cli.terminal_keys import key_reader
from raiden_platform.db import catalog
from raiden_platform.db.engine import session_scope
from raiden_platform.db.states import Verdict
from raiden_platform.errors import EmergencyStop, Interrupted, UserError
from raiden_platform.pacing import prepare_for_control_loops
from raiden_platform.recording.after_commit import (
    RawUploader,
    RecordedEvents,
    not_uploaded,
    prefect_api_configured,
)
from raiden_platform.recording.controls import (
    EpisodeControls,
    KeyReader,
    OperatorControls,
    ScriptedControls,
    attach_pedal,
)
from raiden_platform.recording.lock import data_dir_lock
from raiden_platform.recording.session import EpisodeOutcome, RecordingSession
from raiden_platform.rig import DEFAULT_RIG_FILE, RigConfig, load_rig, resolve_rig_file
from raiden_platform.rig_devices import RigDevices, open_rig
from raiden_platform.storage.configured import store_for

logger = logging.getLogger(__name__)


def _ask(prompt: str) -> str:
    return Prompt.ask(prompt, console=stdout).strip()


def _is_terminal() -> bool:
    return sys.stdin.isatty()


def _pick(kind: str, names: list[str]) -> tuple[str, bool]:
    """Ask for a task or teacher until the answer names one (its number or its name) or is a
    new one after `+ new`; a typo is asked again, with the closest names. (name, is new)."""
    ask = _ask
    choices = [*names, "+ new"]
    for number, name in enumerate(choices, 1):
        stdout.print(f"  {number}. {name}", markup=False)
    while True:
        answer = ask(f"{kind} (number or name)")
        if answer.isdigit() and 1 <= int(answer) <= len(choices):
            answer = choices[int(answer) - 1]
        if answer in names:
            return answer, False
        if answer in ("+ new", "+", "new"):
            new = ask(f"new {kind} name")
            try:
                validate = catalog.validate_slug if kind == "task" else catalog.validate_person_name
                validate(new)
            except UserError as exc:
                info(str(exc))
                continue
            return new, new not in names
        close = difflib.get_close_matches(answer, names, n=3, cutoff=0.6)
        info(f"no {kind} {answer!r}" + (f": did you mean {' or '.join(close)}?" if close else "")
             + f" (give its number or name, or {len(choices)} for a new one)")  # fmt: skip


def _resolve_task_teacher(sessions: sessionmaker[Session] | None, task: str | None,
                          teacher: str | None) -> tuple[str, str, str]:  # fmt: skip
    if sessions is None:
        if task is None or teacher is None:
            raise UserError("the database is unavailable: give --task and --teacher")
        logger.warning("the database is unavailable, so task %r and teacher %r are not checked:"
                       " `raiden register` adds the episodes once it is back and names any it "
                       "does not know", task, teacher)  # fmt: skip
        return task, "", teacher
    with session_scope(sessions) as session:
        if (task is None or teacher is None) and not _is_terminal():
            raise UserError(f"no --{'task' if task is None else 'teacher'} given and no "
                            "terminal to ask on")  # fmt: skip
        if task is not None:
            found = catalog.get_task(session, task)  # a given name must exist
        else:
            name, new = _pick("task", [t.name for t in catalog.list_tasks(session)])
            if new:
                instruction = _ask("instruction (what the robot does)")
                while not instruction:
                    instruction = _ask("instruction (it cannot be empty)")
                found = catalog.add_task(session, name, instruction)
                info(f"added task {name!r}")
            else:
                found = catalog.get_task(session, name)
        if teacher is not None:
            catalog.get_teacher(session, teacher)
        else:
            teacher, new = _pick("teacher", [t.name for t in catalog.list_teachers(session)])
            if new:
                catalog.add_teacher(session, teacher)
                info(f"added teacher {teacher!r}")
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
    with data_dir_lock(data_dir), _sigterm_as_ctrl_c():
        sessions = sessions_or_none(cli)
        try:
            task_name, instruction, teacher_name = _resolve_task_teacher(sessions, task, teacher)
        except KeyboardInterrupt as exc:
            raise Interrupted(f"{_why(exc)} before recording: nothing was recorded") from None
        catch_up(cli, sessions)
        info(
            f"opening rig {config.name!r} ({len(config.arms)} arms, "
            f"{len(config.cameras)} cameras)..."
        )
        started: list[RecordingSession] = []
        try:
            _record(cli, config, sessions, task_name, instruction, teacher_name, episodes,
                    duration, verdict, upload, started)  # fmt: skip
        except KeyboardInterrupt as exc:
            if not started:
                raise Interrupted(f"{_why(exc)} while the rig was opening: nothing was "
                                  "recorded") from None  # fmt: skip
            started[0].interrupted_by = started[0].interrupted_by or (
                f"{_why(exc)} while the rig was closing (the followers may not be home)"
            )
        session = started[0]
    outcomes = session.outcomes
    rows = [(f"{o.task}/{o.index:04d}", str(o.episode_id)[:8], o.verdict.value,
             "yes" if o.complete else "NO", o.robot_samples,
             " ".join(f"{k}:{v}" for k, v in o.camera_frames.items()),
             "yes" if o.registered else "no")
            for o in outcomes]  # fmt: skip
    stdout.print(table(f"Recorded into {data_dir}", ["episode", "id", "verdict", "complete",
                                                     "robot samples", "camera frames",
                                                     "in database"], rows))  # fmt: skip
    if session.interrupted_by is not None:
        raise Interrupted(f"{session.interrupted_by}: {_kept(outcomes)}")
    if isinstance(session.failure, EmergencyStop):
        # Not a fault, but not a normal end either: a script running the session should know.
        info("session ended by the soft e-stop: the followers held, then went home")
        raise typer.Exit(1)
    if session.failure is not None:
        raise UserError(f"recording stopped: {session.failure}")


def _why(exc: BaseException) -> str:
    """Ctrl-C's KeyboardInterrupt carries no message; SIGTERM's says so."""
    return str(exc) or "interrupted by Ctrl-C"


def _kept(outcomes: list[EpisodeOutcome]) -> str:
    """What an interrupted session kept, in one clause."""
    saved = [o for o in outcomes if o.complete]
    parts = [f"{o.task}/{o.index:04d} kept as incomplete in {o.directory}"
             for o in outcomes if not o.complete]  # fmt: skip
    if saved:
        parts.append(f"{len(saved)} episode{'s' * (len(saved) != 1)} saved "
                     f"({', '.join(f'{o.task}/{o.index:04d}' for o in saved)})")  # fmt: skip
    return "; ".join(parts) if parts else "nothing was recorded"


def _record(cli: CliState, config: RigConfig, sessions: sessionmaker[Session] | None,
            task: str, instruction: str, teacher: str, episodes: int | None, duration: float,
            verdict: Verdict, upload: bool | None,
            started: list[RecordingSession]) -> None:  # fmt: skip
    """Open the rig, record, close the rig. The session goes into `started` once the rig is
    open; an interruption at the ready prompt is in its `interrupted_by`."""
    data_dir = cli.settings.data_dir
    # Whether events can be sent loads Prefect's settings (seconds on a busy machine): found
    # out while the rig opens, not after it.
    threading.Thread(target=prefect_api_configured, name="load-prefect", daemon=True).start()
    with open_rig(config, on_ready=lambda message: info(f"  {message}")) as devices, \
            key_reader() as keys, ExitStack() as inputs:  # fmt: skip
        prepare_for_control_loops()
        session = RecordingSession(devices, data_dir, sessions, task=task,
                                   instruction=instruction, teacher=teacher,
                                   on_event=info)  # fmt: skip
        started.append(session)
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
            session.run(controls)
        except KeyboardInterrupt as exc:  # at the ready prompt: nothing was being recorded
            session.interrupted_by = session.interrupted_by or f"{_why(exc)} at the ready prompt"
        finally:
            _finish(uploader, events)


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


def register(app: typer.Typer) -> None:
    app.command("record")(record_command)
