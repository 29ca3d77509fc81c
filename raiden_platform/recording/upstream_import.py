"""Importing episodes recorded by the upstream toolkit (TRI-ML/raiden) in its raw layout:

    <root>/<task>/<NNNN>/metadata.json, robot_data.npz, cameras/<name>.svo2|.bag|.db3

Their files are never modified. For each, the import writes an import record in this
platform's place for the episode, `<data_dir>/raw/<task>/<NNNN>/` (`upstream.json`: where the
files are, the episode id, teacher, verdict, reference camera; `manifest.json`: sha256 and
size of every file, the same rows as `episode_files`), and registers the episode in one
transaction. From then on every path that takes an episode (convert, process, the sweep,
reprocess) reads it through `upstream_episode` like one of the platform's own.

The UUID comes from task, index and metadata content. Importing again is a no-op; an
episode whose files changed since is refused naming the file (`UpstreamChangedError`), and
one whose task/index another episode holds is refused too (`EpisodeIndexTakenError`). Bad
input (unparseable metadata, a camera named in it without a recording, a reference camera
that is not one of the cameras, robot data missing or on a camera frame clock) is
registered with state `failed` and the reason, and the other episodes go on.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import shutil
import uuid
import zipfile
import zlib
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
from sqlalchemy.orm import Session, sessionmaker

from raiden_platform import episode as layout
from raiden_platform.atomic_files import sha256_file, write_json_atomic
from raiden_platform.db import catalog
from raiden_platform.db import episodes as db_episodes
from raiden_platform.db.engine import session_scope
from raiden_platform.db.models import Episode, EpisodeFile
from raiden_platform.db.states import FileKind, ProcessingState, RecordingState, Verdict
from raiden_platform.episode import Manifest, ManifestEntry
from raiden_platform.errors import (
    AlreadyExistsError,
    EpisodeIndexTakenError,
    NotFoundError,
    RaidenError,
    UpstreamChangedError,
)
from raiden_platform.recording.registration import ensure_index_free
from raiden_platform.recording.upstream_db import UpstreamDatabase
from raiden_platform.upstream_episode import (
    ImportRecord,
    UpstreamMetadata,
    parse_upstream_metadata,
    parse_upstream_time,
    read_import_record,
)

logger = logging.getLogger(__name__)

#: UUIDs of imported episodes live in their own namespace.
IMPORT_NAMESPACE = uuid.UUID("6f1c2a4e-9b1d-4f7e-8f55-2d0c3a9e7b10")
STEP_FRACTION = 0.5  # repeated timestamps above this share mean a step-function clock
_OWN_FILES = (layout.IMPORT_RECORD_FILE, layout.MANIFEST_FILE)


@dataclass(frozen=True, slots=True)
class ImportedEpisode:
    episode_id: uuid.UUID | None
    task: str
    index: int
    directory: Path
    outcome: str  # "imported", "already", "failed" (registered, cannot convert), "refused"
    reason: str | None = None
    warnings: tuple[str, ...] = ()

    @property
    def new(self) -> bool:
        return self.outcome in ("imported", "failed")


def robot_clock_problem(timestamps: np.ndarray) -> str | None:
    """Describe a robot clock that is really a camera frame clock, or None if it looks sane."""
    if len(timestamps) < 10:
        return None
    steps = np.diff(timestamps.astype(np.int64))
    repeated = float(np.mean(steps == 0))
    if repeated > STEP_FRACTION:
        moving = steps[steps > 0]
        step_ms = float(np.median(moving)) / 1e6 if len(moving) else 0.0
        return (
            f"robot timestamps repeat in {repeated:.0%} of samples and advance in "
            f"{step_ms:.1f} ms steps: they come from a RealSense frame clock (upstream's "
            "step-function bug), so joints cannot be aligned to frames better than a frame"
        )
    if np.any(steps < 0):
        return "robot timestamps go backwards"
    return None


def upstream_episodes(root: Path) -> list[Path]:
    return sorted(
        p for p in root.glob("*/[0-9][0-9][0-9][0-9]")
        if p.is_dir() and (p / layout.METADATA_FILE).is_file()
    )  # fmt: skip


def import_directory(sessions: sessionmaker[Session], root: Path, data_dir: Path, teacher: str,
                     rig: str, *, upstream_db: UpstreamDatabase | None = None,
                     reference_camera: str | None = None,
                     as_task: str | None = None) -> list[ImportedEpisode]:  # fmt: skip
    """Import every upstream episode under `root`, each in its own transaction; safe to
    repeat. A refused episode is reported and the others go on. With `as_task`, every
    episode is imported under that task name (its index kept), e.g. when its own is taken."""
    catalog.validate_person_name(teacher)
    if as_task is not None:
        catalog.validate_slug(as_task)
    results = []
    for directory in upstream_episodes(root):
        try:
            results.append(import_episode(sessions, directory, data_dir, teacher, rig,
                                          upstream_db=upstream_db,
                                          reference_camera=reference_camera,
                                          as_task=as_task))  # fmt: skip
        except RaidenError as exc:
            task, index = as_task or directory.parent.name, int(directory.name)
            logger.debug("%s/%04d refused: %s", task, index, exc)  # the caller reports it
            results.append(ImportedEpisode(None, task, index, directory, "refused", str(exc)))
    return results


def _source_files(source: Path) -> list[Path]:
    return sorted(p for p in source.rglob("*") if p.is_file()
                  and p.relative_to(source).as_posix() not in _OWN_FILES)  # fmt: skip


def _manifest(source: Path, episode_id: uuid.UUID,
              complete: bool) -> tuple[Manifest, dict[str, int]]:  # fmt: skip
    files = _source_files(source)
    entries = [ManifestEntry(path=p.relative_to(source).as_posix(), bytes=p.stat().st_size,
                             sha256=sha256_file(p)) for p in files]  # fmt: skip
    mtimes = {p.relative_to(source).as_posix(): p.stat().st_mtime_ns for p in files}
    return Manifest(episode_id=episode_id, complete=complete, created_at=datetime.now(UTC),
                    files=entries), mtimes  # fmt: skip


def _check_unchanged(record: ImportRecord, pointer: Path, source: Path) -> None:
    """Refuse (naming the file) an imported episode whose files differ from its manifest."""
    label = f"{record.task}/{record.episode_index:04d}"
    manifest = Manifest.model_validate_json((pointer / layout.MANIFEST_FILE).read_bytes())
    listed = {e.path for e in manifest.files}
    for entry in manifest.files:
        path = source / entry.path
        if not path.is_file():
            raise UpstreamChangedError(label, str(path), "missing")
        stat = path.stat()
        if stat.st_size != entry.bytes:
            raise UpstreamChangedError(
                label, str(path), f"{stat.st_size} bytes, not {entry.bytes},"
            )
        if (
            record.mtimes_ns.get(entry.path) != stat.st_mtime_ns
            and sha256_file(path) != entry.sha256
        ):
            raise UpstreamChangedError(label, str(path), "content changed")
    for path in _source_files(source):
        if path.relative_to(source).as_posix() not in listed:
            raise UpstreamChangedError(label, str(path), "added")


def _problems(source: Path, metadata: UpstreamMetadata | None, reference: str | None
              ) -> tuple[list[str], list[str]]:  # fmt: skip
    """(why it cannot be converted, what is odd but convertible)."""
    problems: list[str] = []
    warnings: list[str] = []
    if metadata is None:
        return problems, warnings
    recordings = {p.stem for p in (source / layout.CAMERAS_DIR).glob("*.*")}
    for camera in metadata.cameras:
        if camera not in recordings:
            problems.append(f"{source / layout.CAMERAS_DIR}: no recording for camera {camera!r}, "
                            "which metadata.json names")  # fmt: skip
    if not metadata.cameras:
        problems.append(f"{source / layout.METADATA_FILE}: names no camera")
    if reference is not None and reference not in metadata.cameras:
        problems.append(f"reference camera {reference!r} is not one of the cameras "
                        f"{metadata.cameras} in {source / layout.METADATA_FILE}")  # fmt: skip
    robot = source / layout.ROBOT_DATA_FILE
    try:
        with robot.open("rb") as file, np.load(file, allow_pickle=False) as data:
            stamps = data["timestamps"] if "timestamps" in data.files else None
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error) as exc:
        problems.append(f"{robot}: not readable ({exc})")
        return problems, warnings
    if stamps is None:
        problems.append(f"{robot}: no timestamps array")
    elif problem := robot_clock_problem(stamps):
        problems.append(f"{robot}: {problem}")
    if metadata.task_name != source.parent.name:
        warnings.append(f"metadata.json names task {metadata.task_name!r}; its directory "
                        f"{source.parent.name!r} is used")  # fmt: skip
    if not metadata.complete:
        warnings.append("upstream marked this episode incomplete")
    return problems, warnings


def import_episode(sessions: sessionmaker[Session], source: Path, data_dir: Path, teacher: str,
                   rig: str, *, upstream_db: UpstreamDatabase | None = None,
                   reference_camera: str | None = None,
                   as_task: str | None = None) -> ImportedEpisode:  # fmt: skip
    """Import one upstream episode (see the module doc). Raises EpisodeIndexTakenError,
    UpstreamChangedError, or InvalidNameError for a task directory that is not a slug."""
    task, index = as_task or source.parent.name, int(source.name)
    label = f"{task}/{index:04d}"
    pointer = layout.episode_dir(data_dir, task, index)
    same_dir = pointer.resolve() == source.resolve()
    existing = read_import_record(pointer) if pointer.is_dir() else None
    if existing is not None:
        if existing.source(pointer).resolve() != source.resolve():
            raise EpisodeIndexTakenError(label, f"the upstream episode {existing.source(pointer)}")
        _check_unchanged(existing, pointer, source)
        with session_scope(sessions) as session:
            if session.get(Episode, existing.episode_id) is not None:
                return ImportedEpisode(existing.episode_id, task, index, source, "already")
    elif pointer.exists() and not same_dir:
        raise EpisodeIndexTakenError(label, f"the directory {pointer}")
    metadata_bytes = _read_or_empty(source / layout.METADATA_FILE)
    episode_id = (
        existing.episode_id
        if existing
        else uuid.uuid5(
            IMPORT_NAMESPACE, f"{task}/{index}/{hashlib.sha256(metadata_bytes).hexdigest()}"
        )
    )
    metadata: UpstreamMetadata | None = None
    problems: list[str] = []
    try:
        metadata = parse_upstream_metadata(source / layout.METADATA_FILE)
    except ValueError as exc:
        problems.append(f"{source / layout.METADATA_FILE}: {exc}")
    more, warnings = _problems(source, metadata, reference_camera)
    problems += more
    found = upstream_db.lookup(source.parent.name, index) if upstream_db is not None else None
    who = (found.teacher if found and found.teacher else None) or teacher
    instruction = (found.instruction if found else None) or (metadata.task_instruction
                                                             if metadata else "")  # fmt: skip
    complete = metadata.complete if metadata else False
    manifest, mtimes = _manifest(source, episode_id, complete)
    record = ImportRecord(
        source_dir="." if same_dir else str(source.resolve()), episode_id=episode_id, task=task,
        episode_index=index, teacher=who, rig=rig,
        verdict=(found.verdict if found else Verdict.PENDING).value,
        task_instruction=instruction or None, reference_camera=reference_camera,
        imported_at=datetime.now(UTC), problem="; ".join(problems) or None, mtimes_ns=mtimes,
    )  # fmt: skip
    written = _write_record(pointer, record, manifest, same_dir)
    try:
        with session_scope(sessions) as session:
            _register(session, data_dir, pointer, record, manifest, metadata, instruction)
    except BaseException:
        _remove_record(pointer, written)
        raise
    for line in [*problems, *warnings]:
        logger.debug("%s: %s", label, line)  # returned to the caller, which reports it
    outcome = "failed" if problems else "imported"
    return ImportedEpisode(episode_id, task, index, source, outcome,
                           "; ".join(problems) or None, tuple(warnings))  # fmt: skip


def _read_or_empty(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except OSError:
        return b""


def _write_record(pointer: Path, record: ImportRecord, manifest: Manifest,
                  same_dir: bool) -> list[Path]:  # fmt: skip
    """The record and manifest (manifest last: the commit marker); what was created."""
    created = [] if same_dir or pointer.exists() else [pointer]
    pointer.mkdir(parents=True, exist_ok=True)
    write_json_atomic(pointer / layout.IMPORT_RECORD_FILE, record.model_dump(mode="json"))
    write_json_atomic(pointer / layout.MANIFEST_FILE, manifest.model_dump(mode="json"))
    return created + [pointer / name for name in _OWN_FILES]


def _remove_record(pointer: Path, written: list[Path]) -> None:
    for path in written:
        if path == pointer:
            shutil.rmtree(pointer, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)


def _register(session: Session, data_dir: Path, pointer: Path, record: ImportRecord,
              manifest: Manifest, metadata: UpstreamMetadata | None,
              instruction: str) -> Episode:  # fmt: skip
    with contextlib.suppress(AlreadyExistsError):
        catalog.add_teacher(session, record.teacher)
    try:
        catalog.get_task(session, record.task)
    except NotFoundError:
        catalog.add_task(session, record.task, instruction)
    label = f"{record.task}/{record.episode_index:04d}"
    ensure_index_free(session, record.task, record.episode_index, label)
    ended = parse_upstream_time(metadata.timestamp) if metadata is not None else None
    started = ended - timedelta(seconds=metadata.duration_s) if ended and metadata else None
    episode = db_episodes.register_episode(session, db_episodes.NewEpisode(
        id=record.episode_id, task=record.task, teacher=record.teacher, rig=record.rig,
        episode_index=record.episode_index, raw_path=layout.relative_to_data(data_dir, pointer),
        recording_state=RecordingState.RECORDED if metadata is None or metadata.complete
        else RecordingState.INCOMPLETE,
        verdict=Verdict(record.verdict), started_at=started, ended_at=ended,
        robot_frame_count=metadata.robot_frames if metadata else None,
        robot_hz=metadata.robot_hz if metadata else None,
        cameras=tuple(metadata.cameras) if metadata else (),
    ))  # fmt: skip
    if record.problem:  # registered as it is, so it shows in `raiden status` with its reason
        episode.processing_state = ProcessingState.FAILED
        episode.processing_error = f"import: {record.problem}"
    for entry in manifest.files:
        session.add(EpisodeFile(episode_id=record.episode_id, kind=FileKind.RAW,
                                relative_path=entry.path, bytes=entry.bytes,
                                sha256=entry.sha256))  # fmt: skip
    session.flush()
    return episode
