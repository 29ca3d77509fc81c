"""Tasks, teachers, rigs and the content-addressed snapshots (camera configs, calibrations)."""

from __future__ import annotations

import hashlib
import json
import re
from typing import Any, TypeVar

from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from raiden_platform.db.episode_models import Calibration, CameraConfig, Episode, Rig, Task, Teacher
from raiden_platform.errors import (
    UNKNOWN_TASK_HINT,
    AlreadyExistsError,
    InvalidNameError,
    NotFoundError,
    UserError,
)

SLUG = re.compile(r"[A-Za-z0-9_-]{1,64}")
# People's names may have spaces and accents; only control characters and edge spaces are out.
PERSON_NAME = re.compile(r"[^\x00-\x1f\x7f]{1,64}")

_Named = TypeVar("_Named", Task, Teacher, Rig)


def validate_slug(name: str, kind: str = "task") -> str:
    """Return `name` if it is a slug (letters, digits, `_`, `-`, 1-64 characters)."""
    if not SLUG.fullmatch(name):
        raise InvalidNameError(
            f"invalid {kind} name {name!r}: use 1-64 letters, digits, '_' or '-'"
        )
    return name


def validate_person_name(name: str) -> str:
    if name != name.strip() or not PERSON_NAME.fullmatch(name):
        raise InvalidNameError(
            f"invalid teacher name {name!r}: use 1-64 printable characters, no edge spaces"
        )
    return name


def _add(session: Session, row: _Named, kind: str) -> _Named:
    try:
        with session.begin_nested():
            session.add(row)
    except IntegrityError:
        raise AlreadyExistsError(kind, row.name) from None
    return row


def _get(session: Session, model: type[_Named], name: str, kind: str, hint: str) -> _Named:
    row = session.scalar(select(model).where(model.name == name))
    if row is None:
        raise NotFoundError(kind, name, hint)
    return row


def add_task(session: Session, name: str, instruction: str = "") -> Task:
    return _add(session, Task(name=validate_slug(name), instruction=instruction), "task")


def get_task(session: Session, name: str) -> Task:
    return _get(session, Task, name, "task", UNKNOWN_TASK_HINT)


def list_tasks(session: Session) -> list[Task]:
    return list(session.scalars(select(Task).order_by(Task.name)))


def add_teacher(session: Session, name: str) -> Teacher:
    return _add(session, Teacher(name=validate_person_name(name)), "teacher")


def get_teacher(session: Session, name: str) -> Teacher:
    return _get(
        session,
        Teacher,
        name,
        "teacher",
        "see `raiden teacher list`, or add one with `raiden teacher add`",
    )


def list_teachers(session: Session) -> list[Teacher]:
    return list(session.scalars(select(Teacher).order_by(Teacher.name)))


def validate_instruction(text: str) -> str:
    """A task's language instruction: what a policy is told to do, so never empty."""
    if not text.strip():
        raise InvalidNameError("a task needs an instruction: give -i TEXT (what the robot does)")
    return text.strip()


def set_instruction(session: Session, name: str, instruction: str) -> Task:
    task = get_task(session, name)
    task.instruction = validate_instruction(instruction)
    session.flush()
    return task


def _unreferenced(session: Session, row: Task | Teacher, kind: str, action: str) -> None:
    column = Episode.task_id if isinstance(row, Task) else Episode.teacher_id
    count = session.scalar(select(func.count()).select_from(Episode).where(column == row.id))
    if count:
        episodes = f"{count} episode{'s' * (count != 1)}"
        raise UserError(f"{kind} {row.name!r} has {episodes}: it cannot be {action} (episodes "
                        "keep its name on disk and in datasets)")  # fmt: skip


def rename(session: Session, kind: str, old: str, new: str) -> Task | Teacher:
    """Rename a task or teacher that no episode references."""
    row = get_task(session, old) if kind == "task" else get_teacher(session, old)
    _unreferenced(session, row, kind, "renamed")
    row.name = validate_slug(new) if kind == "task" else validate_person_name(new)
    try:
        with session.begin_nested():
            session.flush()
    except IntegrityError:
        raise AlreadyExistsError(kind, new) from None
    return row


def remove(session: Session, kind: str, name: str) -> None:
    """Remove a task or teacher that no episode references."""
    row = get_task(session, name) if kind == "task" else get_teacher(session, name)
    _unreferenced(session, row, kind, "removed")
    session.delete(row)
    session.flush()


def ensure_rig(session: Session, name: str) -> Rig:
    """The rig named `name`, created on first use (rigs register themselves)."""
    validate_slug(name, kind="rig")
    rig = session.scalar(select(Rig).where(Rig.name == name))
    if rig is not None:
        return rig
    try:
        with session.begin_nested():
            rig = Rig(name=name)
            session.add(rig)
    except IntegrityError:  # another process registered it first
        rig = session.scalars(select(Rig).where(Rig.name == name)).one()
    return rig


def content_sha256(data: dict[str, Any]) -> str:
    """Hash of the canonical JSON form: key order and whitespace do not matter."""
    canonical = json.dumps(data, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    return hashlib.sha256(canonical.encode("utf-8")).hexdigest()


_Snapshot = TypeVar("_Snapshot", CameraConfig, Calibration)


def _snapshot(session: Session, model: type[_Snapshot], data: dict[str, Any]) -> _Snapshot:
    digest = content_sha256(data)
    existing = session.scalar(select(model).where(model.sha256 == digest))
    if existing is not None:
        return existing
    try:
        with session.begin_nested():
            row = model(sha256=digest, data=data)
            session.add(row)
    except IntegrityError:
        row = session.scalars(select(model).where(model.sha256 == digest)).one()
    return row


def snapshot_camera_config(session: Session, data: dict[str, Any]) -> CameraConfig:
    """The stored snapshot of this camera configuration, stored once per distinct content."""
    return _snapshot(session, CameraConfig, data)


def snapshot_calibration(session: Session, data: dict[str, Any]) -> Calibration:
    """The stored snapshot of this calibration result, stored once per distinct content."""
    return _snapshot(session, Calibration, data)
