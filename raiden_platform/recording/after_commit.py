"""What happens after an episode commits, off the recording path: the upload of the raw
episode (when an object store is configured: workers that share no filesystem with the rig
fetch it from there by the keys recorded here), then the Prefect event that wakes the
processing flow. Both run in background threads and can only ever delay themselves, never
the recorder. With an upload, the event waits for it: a worker woken by the event finds the
raw episode in the store (an upload that failed still sends the event; a worker that cannot
find the episode gives it back to a later sweep)."""

from __future__ import annotations

import logging
import os
import queue
import threading
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from sqlalchemy import select, update
from sqlalchemy.orm import Session, sessionmaker

from raiden_platform import prefect_api
from raiden_platform.db.engine import session_scope
from raiden_platform.db.models import Episode, EpisodeFile
from raiden_platform.db.states import FileKind, RecordingState
from raiden_platform.episode import IMPORT_RECORD_FILE, Manifest
from raiden_platform.storage import MANIFEST_NAME, ObjectStore, TreeFile, episode_key, upload_tree

logger = logging.getLogger(__name__)

RECORDED_EVENT = "raiden.episode.recorded"


@dataclass(frozen=True, slots=True)
class CommittedEpisode:
    episode_id: uuid.UUID
    task: str
    index: int
    rig: str
    directory: Path


class _Worker:
    """A daemon thread draining a queue of jobs; `close()` waits up to a limit."""

    def __init__(self, name: str, job: Callable[[CommittedEpisode], None]) -> None:
        self._job = job
        self._queue: queue.Queue[CommittedEpisode | None] = queue.Queue()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def submit(self, item: CommittedEpisode) -> None:
        self._queue.put(item)

    def _run(self) -> None:
        while (item := self._queue.get()) is not None:
            try:
                self._job(item)
            except Exception as exc:  # one failed job must not stop the others
                logger.warning("%s for %s/%04d failed: %s", self._thread.name, item.task,
                               item.index, exc)  # fmt: skip

    def close(self, timeout_s: float) -> bool:
        self._queue.put(None)
        self._thread.join(timeout_s)
        return not self._thread.is_alive()


def prefect_api_configured() -> bool:
    """Only emit when a Prefect API is set: without one, Prefect would start a throwaway
    server in this process and block for ~20 s (prefect-notes §1)."""
    if os.environ.get("PREFECT_API_URL"):
        return True
    prefect_api.quiet_prefect_client()
    try:
        from prefect.settings import get_current_settings
    except ImportError:
        return False
    return get_current_settings().api.url is not None


class RecordedEvents:
    """Emits `raiden.episode.recorded` per committed episode, best effort."""

    def __init__(self) -> None:
        self.enabled = prefect_api_configured()
        self._worker = _Worker("prefect-events", self._emit) if self.enabled else None

    def _emit(self, item: CommittedEpisode) -> None:
        # Asked first: a dead API would lose the event anyway, with Prefect's websocket
        # warnings on the operator's console and ~9 s added to the recorder's exit.
        url = prefect_api.configured_url()
        found = prefect_api.problem(url) if url is not None else "no PREFECT_API_URL"
        if found is not None:
            logger.warning(
                "%s/%04d: %s not sent (the Prefect API at %s: %s); the next sweep of "
                "`raiden serve` picks the episode up", item.task, item.index, RECORDED_EVENT,
                url, found,
            )  # fmt: skip
            return
        prefect_api.quiet_prefect_client()
        from prefect.events import emit_event

        emit_event(
            event=RECORDED_EVENT,
            resource={"prefect.resource.id": f"raiden.episode.{item.episode_id}"},
            payload={
                "episode_uuid": str(item.episode_id),
                "task": item.task,
                "index": item.index,
                "rig": item.rig,
            },
        )

    def submit(self, item: CommittedEpisode) -> None:
        if self._worker is not None:
            self._worker.submit(item)

    def close(self, timeout_s: float = 10.0) -> None:
        if self._worker is not None:
            self._worker.close(timeout_s)


def announce_recorded(episode_id: uuid.UUID, task: str, index: int, rig: str) -> bool:
    """Send `raiden.episode.recorded` for an episode now (as a commit does), waiting for it
    to go out: `raiden label EP success` on a recorded episode wakes processing at once, not
    at the next sweep. False when no Prefect API is configured."""
    events = RecordedEvents()
    if not events.enabled:
        return False
    events.submit(CommittedEpisode(episode_id, task, index, rig, Path()))
    events.close()
    return True


class RawUploader:
    """Uploads each committed raw episode (manifest last), records the keys in the DB, then
    hands the episode to `then` (the recorded event), whether the upload worked or not."""

    def __init__(self, store: ObjectStore, prefix: str, sessions: sessionmaker[Session] | None,
                 then: Callable[[CommittedEpisode], None] | None = None) -> None:  # fmt: skip
        self.store = store
        self.prefix = prefix
        self.sessions = sessions
        self.then = then
        self.uploaded: list[uuid.UUID] = []
        self._worker = _Worker("raw-upload", self._upload_then)

    def _upload_then(self, item: CommittedEpisode) -> None:
        try:
            self._upload(item)
        finally:
            if self.then is not None:
                self.then(item)

    def _upload(self, item: CommittedEpisode) -> None:
        if imported(item.directory):
            logger.info("%s/%04d was imported from upstream: its files stay where they are "
                        "(not uploaded from the rig)", item.task, item.index)  # fmt: skip
            return
        manifest = Manifest.model_validate_json((item.directory / MANIFEST_NAME).read_text())
        key_prefix = episode_key(self.prefix, item.rig, item.task, item.episode_id, "raw",
                                 MANIFEST_NAME).rsplit("/", 1)[0]  # fmt: skip
        files = [TreeFile(e.path, e.sha256, e.bytes) for e in manifest.files]
        results = upload_tree(self.store, item.directory, key_prefix, files)
        if self.sessions is not None:
            now = datetime.now(UTC)
            with session_scope(self.sessions) as session:
                for result in results:
                    relative = result.key.removeprefix(key_prefix + "/")
                    session.execute(
                        update(EpisodeFile)
                        .where(EpisodeFile.episode_id == item.episode_id,
                               EpisodeFile.kind == FileKind.RAW,
                               EpisodeFile.relative_path == relative)
                        .values(s3_key=result.key, uploaded_at=now)
                    )  # fmt: skip
                episode_uri = self.store.uri(key_prefix.rsplit("/", 1)[0])  # raw/'s parent
                session.execute(update(Episode).where(Episode.id == item.episode_id)
                                .values(s3_uri=episode_uri))  # fmt: skip
        self.uploaded.append(item.episode_id)
        logger.info("uploaded %s/%04d to %s", item.task, item.index, self.store.uri(key_prefix))

    def submit(self, item: CommittedEpisode) -> None:
        self._worker.submit(item)

    def close(self, timeout_s: float = 600.0) -> bool:
        return self._worker.close(timeout_s)


def not_uploaded(sessions: sessionmaker[Session], data_dir: Path) -> list[CommittedEpisode]:
    """Recorded episodes in `data_dir` with a raw file that has no object key yet: an upload
    that failed, or was still running when a session ended. Oldest first."""
    with session_scope(sessions) as session:
        missing = (
            select(EpisodeFile.id)
            .where(EpisodeFile.episode_id == Episode.id, EpisodeFile.kind == FileKind.RAW,
                   EpisodeFile.s3_key.is_(None))
            .exists()
        )  # fmt: skip
        query = (
            select(Episode)
            .where(Episode.recording_state == RecordingState.RECORDED, missing)
            .order_by(Episode.created_at)
        )
        found = [
            CommittedEpisode(e.id, e.task.name, e.episode_index, e.rig.name,
                             data_dir / e.raw_path)
            for e in session.scalars(query)
        ]  # fmt: skip
    kept = [item for item in found if (item.directory / MANIFEST_NAME).is_file()]
    return [item for item in kept if not imported(item.directory)]


def imported(directory: Path) -> bool:
    """An episode imported from upstream keeps its files in its source directory, which a
    worker elsewhere cannot fetch from the bucket: it is processed where that is readable."""
    return (directory / IMPORT_RECORD_FILE).is_file()
