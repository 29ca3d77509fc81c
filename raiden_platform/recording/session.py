"""A recording session: the rig opened once, then episodes until the operator quits.

Per episode: READY -> start -> cameras (in parallel) and the 100 Hz robot recorder run ->
stop -> cameras and robot data stop -> verdict (not recorded) -> commit on disk -> register
in the database. Teleoperation runs for the whole session. A fault mid-episode (arm, bus,
camera, disk) stops the episode, holds the followers, keeps what was recorded as incomplete
(quarantined, never deleted) and ends the session with the reason.
"""

from __future__ import annotations

import json
import logging
import threading
import time
import uuid
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker

from raiden_platform import __version__
from raiden_platform import episode as layout
from raiden_platform.atomic_files import write_json_atomic
from raiden_platform.db.states import Verdict
from raiden_platform.devices.camera import RecordingSummary
from raiden_platform.devices.camera_capture import CameraCapture
from raiden_platform.episode import RawMetadata
from raiden_platform.errors import ConfigError, EmergencyStop, RaidenError
from raiden_platform.kinematics.calibration import parse_calibration
from raiden_platform.recording import registration
from raiden_platform.recording.after_commit import CommittedEpisode
from raiden_platform.recording.controls import EpisodeControls
from raiden_platform.recording.episode_writer import EpisodeWriter
from raiden_platform.recording.recovery import recover_episode
from raiden_platform.recording.robot_recorder import RobotRecorder
from raiden_platform.recording.teleop import Teleop
from raiden_platform.rig_devices import RECORDER_PHASE_S, RigDevices

logger = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class EpisodeOutcome:
    episode_id: uuid.UUID
    task: str
    index: int
    directory: Path
    complete: bool
    verdict: Verdict
    robot_samples: int
    camera_frames: dict[str, int]
    registered: bool
    stop_reason: str


def load_calibration(path: Path | None, cameras: Iterable[str] = ()) -> dict[str, Any] | None:
    """The calibration snapshot for this session, or None when the rig names no file. A file
    that is not a usable calibration (kinematics.calibration), or that does not know one of
    `cameras` (the rig's: renamed or added since, so the file is stale), stops the session
    before it records: one line naming the file and the field."""
    if path is None:
        return None
    try:
        value = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ConfigError(f"calibration file {path}: cannot read it ({exc})") from None
    if not isinstance(value, dict):
        raise ConfigError(f"calibration file {path}: expected a JSON object")
    parse_calibration(value, str(path), cameras=cameras)
    return value


def next_free_index(data_dir: Path, task: str) -> int:
    """The smallest index with no raw episode: incomplete ones leave for quarantine, so
    numbering stays dense."""
    used = set(layout.existing_indices(data_dir, task))
    return next(i for i in range(len(used) + 1) if i not in used)


class RecordingSession:
    def __init__(
        self,
        devices: RigDevices,
        data_dir: Path,
        sessions: sessionmaker[Session] | None,
        *,
        task: str,
        instruction: str,
        teacher: str,
        on_event: Callable[[str], None] = lambda message: None,
    ) -> None:
        self.devices = devices
        self.data_dir = data_dir
        self.sessions = sessions
        self.task = task
        self.instruction = instruction
        self.teacher = teacher
        self.on_event = on_event
        self.failure: BaseException | None = None
        #: Set when Ctrl-C (or SIGTERM) ended the session: what, and where.
        self.interrupted_by: str | None = None
        self._abort = threading.Event()
        self.outcomes: list[EpisodeOutcome] = []
        #: Called with each committed episode (events, background upload); never blocks.
        self.after_commit: list[Callable[[CommittedEpisode], None]] = []
        self.teleops: list[Teleop] = []
        config = devices.config
        self.calibration = load_calibration(config.calibration_file,
                                            [c.name for c in config.cameras])  # fmt: skip

    # --- session ---------------------------------------------------------------------------

    def _fail(self, error: BaseException) -> None:
        if self.failure is None:
            self.failure = error
        if isinstance(error, EmergencyStop):
            for teleop in self.teleops:
                teleop.soft_estop()  # hold where they are now, then home
        self._abort.set()

    def run(self, controls: EpisodeControls) -> list[EpisodeOutcome]:
        self.teleops = teleops = self.devices.teleops()
        for teleop in teleops:
            teleop.on_failure = self._fail
            teleop.start()
        try:
            while not self._abort.is_set():
                try:
                    if not controls.wait_start(self._abort):
                        break
                except Exception as exc:  # e.g. a faulted leader's buttons: end the session
                    self._fail(exc)
                    break
                self.outcomes.append(self.record_episode(controls))
        finally:
            for teleop in teleops:
                teleop.stop()  # after a soft e-stop, once it has held and gone home
            self.devices.home_followers(
                skip={t.follower.name for t in teleops if t.went_home or t.is_alive}
            )
        return self.outcomes

    # --- one episode -----------------------------------------------------------------------

    def _start_info(self, episode_id: uuid.UUID, index: int, started: datetime) -> dict[str, Any]:
        config = self.devices.config
        return {
            "episode_id": str(episode_id), "episode_index": index, "task_name": self.task,
            "task_instruction": self.instruction, "teacher": self.teacher, "rig": config.name,
            "reference_camera": config.reference_camera,
            "cameras": [c.name for c in config.cameras],
            **layout.seed_camera_fields({c.name: c.fps for c in config.cameras},
                                        config.reference_camera),
            "metadata_version": layout.METADATA_VERSION, "control": "leader",
            "started_at": started.isoformat(), "software_version": __version__,
            "rig_config": config.describe(),
            "calibration": self.calibration,
            "camera_config": {"cameras": [c.model_dump(mode="json") for c in config.cameras],
                              "reference_camera": config.reference_camera},
        }  # fmt: skip

    def record_episode(self, controls: EpisodeControls) -> EpisodeOutcome:
        index = next_free_index(self.data_dir, self.task)
        directory = layout.episode_dir(self.data_dir, self.task, index)
        episode_id = uuid.uuid4()
        started = datetime.now(UTC)
        start_info = self._start_info(episode_id, index, started)
        writer = EpisodeWriter(directory, start_info)
        if self.calibration is not None:
            write_json_atomic(directory / layout.CALIBRATION_FILE, self.calibration)
        cameras = self.devices.cameras
        reference = cameras[self.devices.config.reference_camera]
        start_times: dict[str, int] = {}

        recording = self._start_cameras(writer, start_times)
        captures = {
            name: CameraCapture(camera)
            for name, camera in cameras.items()
            if not camera.grabs_in_own_process
        }
        for capture in captures.values():
            capture.start()
        prefixes = {a.name: layout.robot_key_prefix(a.role.value, a.side.value)
                    for a in self.devices.config.arms}  # fmt: skip
        recorder = RobotRecorder(self.devices.arms, reference.timestamp_ns, writer.joints,
                                 on_failure=self._fail, phase_s=RECORDER_PHASE_S,
                                 key_prefixes=prefixes)  # fmt: skip
        recorder.start()
        began = time.monotonic()
        self.on_event(f"recording {self.task}/{index:04d} ({episode_id})")
        try:
            if self.failure is None:
                controls.wait_stop(self._abort)
        except KeyboardInterrupt as exc:  # Ctrl-C: stop cleanly, keep the episode as incomplete
            self.interrupted_by = f"{str(exc) or 'interrupted by Ctrl-C'} while recording"
            self._fail(KeyboardInterrupt(str(exc) or "interrupted by Ctrl-C"))
        except Exception as exc:  # e.g. a faulted leader's buttons: a fault like any other
            self._fail(exc)
        timing = recorder.stop()
        duration = time.monotonic() - began  # robot data only: camera start/stop excluded
        for capture in captures.values():
            capture.stop()
        summaries = self._stop_cameras(recording, writer)
        ended = datetime.now(UTC)
        complete = self.failure is None
        verdict = self._ask_verdict(controls) if complete else Verdict.PENDING
        reason = "stopped by the operator" if complete else self._stop_reason()
        metadata = self._metadata(
            start_info,
            index,
            duration,
            ended,
            recorder.samples,
            timing,
            summaries,
            captures,
            start_times,
            verdict,
            complete,
            reason,
        )
        try:
            writer.commit(metadata)
        except Exception as exc:  # disk full, or the joint stream failed: keep what exists
            self._fail(exc)
            complete, reason = False, f"fault: {exc}"
        registered = False
        if not complete:
            try:
                recovered = recover_episode(self.data_dir, directory, __version__)
            except Exception as exc:  # e.g. still no disk space: `raiden recover` later
                logger.error("episode %s left in %s for `raiden recover`: %s", episode_id,
                             directory, exc)  # fmt: skip
            else:
                # Registered as incomplete: the summary says so (it is in the database).
                registered = self._register(
                    lambda s: registration.record_recovered(s, self.data_dir, recovered)
                )
                directory = recovered.quarantine_dir
        else:
            registered = self._register(
                lambda s: registration.register_committed(s, self.data_dir, directory)
            )
        if complete:
            committed = CommittedEpisode(episode_id, self.task, index,
                                         self.devices.config.name, directory)  # fmt: skip
            for hook in self.after_commit:
                hook(committed)
        self.on_event(
            f"saved {self.task}/{index:04d}: {verdict.value}"
            + ("" if complete else f" (incomplete: {reason})")
        )
        return EpisodeOutcome(
            episode_id,
            self.task,
            index,
            directory,
            complete,
            verdict,
            recorder.samples,
            metadata.camera_frames,
            registered,
            reason,
        )

    def _ask_verdict(self, controls: EpisodeControls) -> Verdict:
        try:
            return controls.verdict()
        except EmergencyStop as exc:  # the take itself is whole: kept, its verdict pending
            self._fail(exc)
            return Verdict.PENDING
        except KeyboardInterrupt as exc:  # the same: kept whole, pending, and the session ends
            self.interrupted_by = f"{str(exc) or 'interrupted by Ctrl-C'} at the verdict prompt"
            self._abort.set()
            return Verdict.PENDING

    def _stop_reason(self) -> str:
        return f"{'e-stop' if isinstance(self.failure, EmergencyStop) else 'fault'}: {self.failure}"

    def _start_cameras(self, writer: EpisodeWriter, start_times: dict[str, int]) -> list[str]:
        """Start every camera's recording in parallel; returns those that started. A camera
        that fails ends the episode (as incomplete) instead of escaping it."""
        cameras = self.devices.cameras

        def start(name: str) -> str | None:
            start_times[name] = time.time_ns()
            path = writer.camera_path(name, cameras[name].recording_extension)
            try:
                cameras[name].start_recording(path)
            except Exception as exc:
                self._fail(exc)
                return None
            return name

        with ThreadPoolExecutor(max_workers=max(1, len(cameras))) as pool:
            return [name for name in pool.map(start, cameras) if name is not None]

    def _stop_cameras(self, recording: list[str], writer: EpisodeWriter
                      ) -> dict[str, RecordingSummary]:  # fmt: skip
        cameras = self.devices.cameras

        def stop(name: str) -> RecordingSummary:
            try:
                return cameras[name].stop_recording()
            except Exception as exc:
                self._fail(exc)
                path = writer.camera_path(name, cameras[name].recording_extension)
                return RecordingSummary(path, 0, 0, None, None)

        with ThreadPoolExecutor(max_workers=max(1, len(cameras))) as pool:
            stopped = dict(zip(recording, pool.map(stop, recording), strict=True))
        return {
            name: stopped.get(name) or RecordingSummary(
                writer.camera_path(name, cameras[name].recording_extension), 0, 0, None, None)
            for name in cameras
        }  # fmt: skip

    def _metadata(self, start_info: dict[str, Any], index: int, duration: float,
                  ended: datetime, samples: int, timing: Any,
                  summaries: dict[str, RecordingSummary], captures: dict[str, CameraCapture],
                  start_times: dict[str, int], verdict: Verdict, complete: bool,
                  reason: str) -> RawMetadata:  # fmt: skip
        return RawMetadata.model_validate({
            **start_info,
            "timestamp": ended.isoformat(), "duration_s": round(duration, 3),
            "robot_frames": samples, "robot_hz": round(samples / duration, 1) if duration else 0,
            "complete": complete, "camera_start_times_ns": start_times,
            "verdict": verdict.value, "ended_at": ended.isoformat(),
            "clock_offset_samples": {
                name: [(s.host_ns, s.camera_ns) for s in summary.clock_samples]
                for name, summary in summaries.items()
            },
            # The seed's one offset per camera on its own clock: host - camera, first sample.
            "realsense_clock_offsets": {
                name: summary.clock_samples[0].host_ns - summary.clock_samples[0].camera_ns
                for name, summary in summaries.items() if summary.clock_samples
            },
            "camera_frames": {name: summary.frames for name, summary in summaries.items()},
            "camera_frame_span_ns": {
                name: (s.first_timestamp_ns, s.last_timestamp_ns) for name, s in summaries.items()
                if s.first_timestamp_ns is not None and s.last_timestamp_ns is not None
            },
            "grab_errors": {
                name: summaries[name].grab_errors
                + (captures[name].grab_errors if name in captures else 0)
                for name in summaries
            },
            "robot_loop": timing, "stop_reason": reason,
        })  # fmt: skip

    def _register(self, action: Callable[[sessionmaker[Session]], object]) -> bool:
        """Run a DB action; if the database is unreachable the episode stays on disk and
        `raiden register` (or the next `raiden record`) catches up."""
        if self.sessions is None:
            return False
        try:
            action(self.sessions)
        except (SQLAlchemyError, RaidenError) as exc:
            logger.warning(
                "episode saved on disk but not registered (%s); run `raiden register`",
                str(exc).splitlines()[0],
            )
            return False
        return True
