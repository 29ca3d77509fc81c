"""One grab loop per camera: frames are counted, and every failed grab is counted, logged (at a
limited rate) and recorded in the metadata, never ignored. Used by the recorder for cameras
in its own process and by each camera's child process (`camera_process`)."""

from __future__ import annotations

import logging
import threading
import time

from raiden_platform.devices.camera import Camera

logger = logging.getLogger(__name__)

WARN_EVERY_S = 5.0


class CameraCapture:
    def __init__(self, camera: Camera, timeout_s: float = 0.5) -> None:
        self.camera = camera
        self.timeout_s = timeout_s
        #: Whether a missing frame counts as a grab error (only while recording).
        self.counting = True
        self.frames = 0
        self.grab_errors = 0
        self.last_timestamp_ns: int | None = None
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"camera-{camera.name}", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def reset(self, *, counting: bool) -> None:
        """Start counting afresh (a new recording), or stop counting."""
        self.frames = self.grab_errors = 0
        self.counting = counting

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=self.timeout_s + 2)

    def _run(self) -> None:
        last_warning = 0.0
        while not self._stop.is_set():
            try:
                frame = self.camera.grab(self.timeout_s)
            except Exception as exc:
                self.error = exc
                logger.error("camera %s: grab failed: %s", self.camera.name, exc)
                return
            if frame is None:
                if not self.counting:
                    continue
                self.grab_errors += 1
                if time.monotonic() - last_warning > WARN_EVERY_S:
                    last_warning = time.monotonic()
                    logger.warning(
                        "camera %s: no frame within %.1f s (%d so far)",
                        self.camera.name,
                        self.timeout_s,
                        self.grab_errors,
                    )
                continue
            self.frames += 1
            self.last_timestamp_ns = frame.timestamp_ns
