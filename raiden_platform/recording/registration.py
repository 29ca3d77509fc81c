"""Registering committed episodes in the database, in one transaction each, and catching up
on episodes that were saved while the database was unreachable."""

from __future__ import annotations

import logging
import uuid
from pathlib import Path

from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from raiden_platform import episode as layout
from raiden_platform.db import episodes as db_episodes
from raiden_platform.db.catalog import ensure_rig, get_task, get_teacher
from raiden_platform.db.engine import session_scope
from raiden_platform.db.models import Episode, EpisodeFile, Task, Teacher
from raiden_platform.db.states import FileKind, RecordingState, Verdict
from raiden_platform.episode import Manifest, RawMetadata
from raiden_platform.errors import EpisodeIndexTakenError
from raiden_platform.recording.recovery import RecoveredEpisode

logger = logging.getLogger(__name__)


def _read(directory: Path) -> tuple[RawMetadata, Manifest]:
    metadata = RawMetadata.model_validate_json((directory / layout.METADATA_FILE).read_text())
    manifest = Manifest.model_validate_json((directory / layout.MANIFEST_FILE).read_text())
    return metadata, manifest


def _add_files(session: Session, episode_id: uuid.UUID, manifest: Manifest) -> None:
    for entry in manifest.files:
        session.add(
            EpisodeFile(
                episode_id=episode_id,
                kind=FileKind.RAW,
                relative_path=entry.path,
                bytes=entry.bytes,
                sha256=entry.sha256,
            )
        )


def ensure_index_free(session: Session, task: str, index: int, label: str) -> None:
    """Raise EpisodeIndexTakenError when a live episode already holds task/index (the
    database's unique index would refuse the row with an opaque IntegrityError)."""
    holder = session.scalar(
        select(Episode).join(Task).where(
            Task.name == task, Episode.episode_index == index,
            Episode.recording_state.in_([RecordingState.RECORDING, RecordingState.RECORDED]),
        )
    )  # fmt: skip
    if holder is not None:
        raise EpisodeIndexTakenError(label, f"episode {holder.id} ({holder.raw_path})")


def register_directory(
    session: Session, data_dir: Path, directory: Path, state: RecordingState
) -> Episode:
    """Insert the episode (and its files) described by `directory`'s metadata and manifest."""
    metadata, manifest = _read(directory)
    if state is RecordingState.RECORDED:
        label = f"{metadata.task_name}/{metadata.episode_index:04d}"
        ensure_index_free(session, metadata.task_name, metadata.episode_index, label)
    new = db_episodes.NewEpisode(
        id=metadata.episode_id,
        task=metadata.task_name,
        teacher=metadata.teacher,
        rig=metadata.rig,
        episode_index=metadata.episode_index,
        raw_path=layout.relative_to_data(data_dir, directory),
        recording_state=state,
        verdict=Verdict(metadata.verdict),
        started_at=metadata.started_at,
        ended_at=metadata.ended_at,
        robot_frame_count=metadata.robot_frames,
        robot_hz=metadata.robot_hz,
        cameras=tuple(metadata.cameras),
        camera_config=metadata.camera_config or None,
        calibration=metadata.calibration,
    )
    episode = db_episodes.register_episode(session, new)
    _add_files(session, episode.id, manifest)
    return episode


def register_committed(sessions: sessionmaker[Session], data_dir: Path, directory: Path) -> Episode:
    with session_scope(sessions) as session:
        return register_directory(session, data_dir, directory, RecordingState.RECORDED)


def record_recovered(
    sessions: sessionmaker[Session], data_dir: Path, recovered: RecoveredEpisode
) -> None:
    """Mark a quarantined episode `incomplete`: update its row, or create one for the record."""
    with session_scope(sessions) as session:
        row = session.get(Episode, recovered.episode_id)
        if row is None:
            metadata = recovered.metadata
            get_task(session, metadata.task_name)
            get_teacher(session, metadata.teacher)
            ensure_rig(session, metadata.rig)
            register_directory(
                session, data_dir, recovered.quarantine_dir, RecordingState.INCOMPLETE
            )
        elif row.recording_state is RecordingState.RECORDING:
            db_episodes.set_recording_state(session, row.id, RecordingState.INCOMPLETE)
            row.raw_path = layout.relative_to_data(data_dir, recovered.quarantine_dir)


def _committed_directories(data_dir: Path) -> list[tuple[Path, RecordingState]]:
    """Episode directories with a manifest: under raw/ (recorded) and quarantine/
    (incomplete, kept after a fault or a crash)."""
    found = []
    for area, state in ((layout.RAW_DIR, RecordingState.RECORDED),
                        (layout.QUARANTINE_DIR, RecordingState.INCOMPLETE)):  # fmt: skip
        root = data_dir / area
        if root.is_dir():
            found += [(manifest.parent, state)
                      for manifest in sorted(root.glob(f"*/*/{layout.MANIFEST_FILE}"))
                      # an import record: registered by `register --import`, not from here
                      if not (manifest.parent / layout.IMPORT_RECORD_FILE).exists()]  # fmt: skip
    return found


def unregistered_episodes(sessions: sessionmaker[Session],
                          data_dir: Path) -> list[tuple[Path, RecordingState]]:  # fmt: skip
    """Committed or quarantined episode directories whose UUID the database does not know
    (saved while it was unreachable)."""
    found = {_read(d)[0].episode_id: (d, state) for d, state in _committed_directories(data_dir)}
    if not found:
        return []
    with session_scope(sessions) as session:
        known = set(session.scalars(select(Episode.id).where(Episode.id.in_(list(found)))))
    return [item for episode_id, item in found.items() if episode_id not in known]


def register_found(sessions: sessionmaker[Session], data_dir: Path, directory: Path,
                   state: RecordingState) -> Episode:  # fmt: skip
    with session_scope(sessions) as session:
        return register_directory(session, data_dir, directory, state)


def unknown_names(sessions: sessionmaker[Session],
                  pending: list[tuple[Path, RecordingState]]) -> dict[Path, list[str]]:  # fmt: skip
    """For each episode directory, every task or teacher name its metadata gives that
    the database does not know (`task 'pick_cube'`), so all can be reported at once."""
    with session_scope(sessions) as session:
        tasks = set(session.scalars(select(Task.name)))
        teachers = set(session.scalars(select(Teacher.name)))
    found: dict[Path, list[str]] = {}
    for directory, _ in pending:
        metadata = _read(directory)[0]
        missing = [f"task {metadata.task_name!r}"] if metadata.task_name not in tasks else []
        if metadata.teacher not in teachers:
            missing.append(f"teacher {metadata.teacher!r}")
        if missing:
            found[directory] = missing
    return found
