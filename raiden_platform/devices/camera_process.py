"""A camera in its own process.

Camera SDK calls can hold Python's GIL for milliseconds (pushing a frame into pyrealsense2's
recorder measured up to 5 ms), which stalls the 100 Hz teleop and recording loops of the
process that makes them. `CameraProcess` runs the real camera in a child process instead:
control messages are JSON over a pipe (`pipe_child`: no pickled data), the child drains and
counts frames itself, and a simulated camera draws the followers from the motor simulator's
shared history of their states (sim/follower_states.py), attached by name.

`timestamp_ns()` is local: host time plus the camera-minus-host offset that the child reports
about once a second, which is how a RealSense reference clock is read (never a 30 Hz step);
a new offset that would step it back is slewed in (`clock_estimate`).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import signal
import threading
import time
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any, cast

from pydantic import TypeAdapter

from raiden_platform.devices.camera import (
    Camera,
    CameraFrame,
    ClockSample,
    Intrinsics,
    RecordingSummary,
)
from raiden_platform.devices.camera_capture import CameraCapture
from raiden_platform.devices.clock_estimate import ClockEstimate
from raiden_platform.devices.config import (
    CameraConfig,
    RealSenseCameraConfig,
    SimCameraConfig,
    ZedCameraConfig,
)
from raiden_platform.devices.pipe_child import PipeChild, report_started, serve_requests
from raiden_platform.errors import CameraError, DeviceNotFoundError
from raiden_platform.pacing import HELPER_PRIORITY, try_realtime_priority

logger = logging.getLogger(__name__)

# cast: mypy's incremental cache loses the TypeForm of an Annotated union on a second run
# and then rejects the argument; the declared type is what callers see.
_CONFIG: TypeAdapter[SimCameraConfig | RealSenseCameraConfig | ZedCameraConfig] = TypeAdapter(
    cast(Any, CameraConfig)
)
_ERRORS: dict[str, type[Exception]] = {"DeviceNotFoundError": DeviceNotFoundError}
OFFSET_REFRESH_S = 1.0
START_TIMEOUT_S = 60.0
CAMERA_NICENESS = 10


def _summary_json(summary: RecordingSummary, grab_errors: int) -> dict[str, Any]:
    return {"path": str(summary.path), "frames": summary.frames,
            "grab_errors": summary.grab_errors + grab_errors,
            "first": summary.first_timestamp_ns, "last": summary.last_timestamp_ns,
            "samples": [[s.host_ns, s.camera_ns] for s in summary.clock_samples]}  # fmt: skip


class _Server:
    """The child's side: one camera, a drain loop, and the command loop."""

    def __init__(self, camera: Camera) -> None:
        self.camera = camera
        self.recording = False
        self.closed = False
        # Frames must be taken as they come even between episodes; only recording counts.
        self._capture = CameraCapture(camera)
        self._capture.counting = False

    def handle(self, command: str, args: dict[str, Any]) -> Any:
        camera = self.camera
        if command == "open":
            camera.open()
            self._capture.start()
            return {
                "extension": camera.recording_extension,
                "intrinsics": dataclasses.asdict(camera.intrinsics()),
            }
        if command == "start_recording":
            self._capture.reset(counting=False)
            camera.start_recording(Path(args["path"]))
            self._capture.reset(counting=True)
            self.recording = True
            return None
        if command == "stop_recording":
            self.recording = False
            self._capture.counting = False
            return _summary_json(camera.stop_recording(), self._capture.grab_errors)
        if command == "clock":
            host_before = time.time_ns()
            camera_ns = camera.timestamp_ns()
            return [(host_before + time.time_ns()) // 2, camera_ns]
        if command == "clock_samples":
            return [[s.host_ns, s.camera_ns] for s in camera.clock_samples()]
        if command == "close":
            self.closed = True
            self._capture.stop()
            if self.recording:  # finish the file rather than leave it partial
                self.recording = False
                camera.stop_recording()
            camera.close()
            return None
        raise ValueError(f"unknown camera command {command!r}")


def _serve(conn: Connection, config_json: str, seed: int, follower_states: str | None) -> None:
    from raiden_platform.devices.factory import make_camera

    # Ctrl-C reaches the whole process group; the parent decides when a recording stops,
    # so the child must not die with its file half written.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    states = None
    server: _Server | None = None
    try:
        try:
            if follower_states is not None:
                from raiden_platform.devices.sim.follower_states import FollowerStates

                states = FollowerStates.attach(follower_states)
            pose_source = states.captured_at if states is not None else None
            server = _Server(make_camera(_CONFIG.validate_json(config_json), seed=seed,
                                         pose_source=pose_source))  # fmt: skip
        except Exception as exc:  # e.g. the SDK is missing: the parent raises it
            report_started(conn, exc)
            return
        # Frames carry their own hardware timestamps and the SDK queues them, so a camera can
        # wait a few milliseconds for a core; the control loops of the parent cannot. Not
        # before: starting up (imports, the camera) at full priority keeps the rig's opening
        # short on a busy machine.
        os.nice(CAMERA_NICENESS)
        report_started(conn)
        serve_requests(conn, server.handle, last="close")
    except OSError:
        return  # the parent went away; `finally` still finishes the recording
    finally:
        if server is not None and not server.closed:
            server.handle("close", {})  # finishes a recording that is still running
        if states is not None:
            states.close()


class CameraProcess(Camera):
    #: The child grabs and counts frames itself; no grab loop is needed in this process.
    grabs_in_own_process = True

    def __init__(self, config: CameraConfig, *, seed: int = 0,
                 follower_states: str | None = None) -> None:  # fmt: skip
        """`follower_states`: the name of the `FollowerStates` block a simulated camera draws
        the followers from (none: it draws its default motion)."""
        self.config = config
        self.name = config.name
        self.recording_extension = ".db3" if config.type != "zed" else ".svo2"
        self._seed = seed
        self._follower_states = follower_states
        self._child = PipeChild(f"camera-{self.name}", self._error, _ERRORS)
        self._intrinsics: Intrinsics | None = None
        self._clock = ClockEstimate()  # from the child's (host_ns, camera_ns) readings
        self._stop = threading.Event()
        self._helper: threading.Thread | None = None

    def _error(self, message: str) -> CameraError:
        return CameraError(f"camera {self.name!r}: {message}", device=self.name)

    def _call(self, command: str, timeout_s: float = 30.0, **args: Any) -> Any:
        return self._child.call(command, timeout_s, **args)

    def open(self) -> None:
        try:
            self._open()
        except BaseException:
            self.close()  # no orphan process
            raise

    def _open(self) -> None:
        self._child.start(_serve, _CONFIG.dump_json(self.config).decode(), self._seed,
                          self._follower_states, timeout_s=START_TIMEOUT_S)  # fmt: skip
        opened = self._call("open")
        self.recording_extension = opened["extension"]
        fields = opened["intrinsics"]
        self._intrinsics = Intrinsics(**{**fields, "coeffs": tuple(fields["coeffs"])})
        self._clock = ClockEstimate()  # a camera opened again may restart its clock
        self._refresh_offset()
        self._helper = threading.Thread(target=self._background, daemon=True,
                                        name=f"camera-proxy-{self.name}")  # fmt: skip
        self._helper.start()

    def _refresh_offset(self) -> None:
        host_ns, camera_ns = self._call("clock")
        self._clock.update(host_ns, camera_ns)

    def _background(self) -> None:
        """Refresh the clock offset about once a second."""
        try_realtime_priority(HELPER_PRIORITY)
        while not self._stop.wait(OFFSET_REFRESH_S):
            try:
                self._refresh_offset()
            except Exception as exc:  # the child may be gone at shutdown; keep the last offset
                logger.debug("camera %s proxy: %s", self.name, exc)

    def close(self) -> None:
        self._stop.set()
        if self._helper is not None:
            self._helper.join(timeout=2)
        self._child.stop("close", timeout_s=10)

    def start_recording(self, path: Path) -> None:
        self._call("start_recording", path=str(path))

    def stop_recording(self) -> RecordingSummary:
        s = self._call("stop_recording", timeout_s=120)
        return RecordingSummary(
            Path(s["path"]),
            s["frames"],
            s["grab_errors"],
            s["first"],
            s["last"],
            tuple(ClockSample(h, c) for h, c in s["samples"]),
        )

    def grab(self, timeout_s: float = 1.0) -> CameraFrame | None:
        raise CameraError(f"camera {self.name!r} runs in its own process; its frames are "
                          "counted there", device=self.name)  # fmt: skip

    def timestamp_ns(self) -> int:
        return self._clock.now()

    def intrinsics(self) -> Intrinsics:
        if self._intrinsics is None:
            raise CameraError(f"camera {self.name!r} is not open", device=self.name)
        return self._intrinsics

    def clock_samples(self) -> list[ClockSample]:
        return [ClockSample(h, c) for h, c in self._call("clock_samples")]
