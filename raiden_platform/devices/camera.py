"""The camera interface every backend implements (RealSense, ZED, simulated)."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Self

import numpy as np
import numpy.typing as npt

from raiden_platform.optics import Intrinsics

__all__ = ["Camera", "CameraFrame", "ClockSample", "Intrinsics", "RecordingSummary"]


@dataclass(frozen=True, slots=True)
class ClockSample:
    """One simultaneous reading of the host clock and the camera's clock, for fitting the
    offset (and, with several samples, the drift) between them."""

    host_ns: int
    camera_ns: int


@dataclass(frozen=True, slots=True)
class CameraFrame:
    """One captured frame. `timestamp_ns` is on the camera's own clock; `host_ns` is the host
    time (time.time_ns) when the frame reached us."""

    index: int
    timestamp_ns: int
    host_ns: int
    color: npt.NDArray[np.uint8]  # H x W x 3, RGB
    depth: npt.NDArray[np.uint16] | None = None  # H x W, depth units as the backend says


@dataclass(frozen=True, slots=True)
class RecordingSummary:
    """What a finished recording holds, as the camera saw it."""

    path: Path
    frames: int
    grab_errors: int
    first_timestamp_ns: int | None
    last_timestamp_ns: int | None
    clock_samples: tuple[ClockSample, ...] = field(default=())


class Camera(ABC):
    """Lifecycle: open() -> [start_recording(path) -> grab()... -> stop_recording()]... -> close().
    Also a context manager (open on enter, close on exit)."""

    name: str
    #: File extension of recordings, with the dot (".db3", ".bag", ".svo2").
    recording_extension: str
    #: True when frames are grabbed and counted elsewhere (CameraProcess): a recorder needs
    #: no grab loop of its own then.
    grabs_in_own_process: bool = False

    @abstractmethod
    def open(self) -> None: ...

    @abstractmethod
    def close(self) -> None: ...

    @abstractmethod
    def start_recording(self, path: Path) -> None:
        """Start writing the camera's native recording to `path`."""

    @abstractmethod
    def grab(self, timeout_s: float = 1.0) -> CameraFrame | None:
        """The next frame, or None if none arrived within `timeout_s`."""

    @abstractmethod
    def stop_recording(self) -> RecordingSummary:
        """Finish and close the recording file; returns what it holds."""

    @abstractmethod
    def timestamp_ns(self) -> int:
        """Now, on the camera's clock."""

    @abstractmethod
    def intrinsics(self) -> Intrinsics: ...

    @abstractmethod
    def clock_samples(self) -> list[ClockSample]:
        """Host/camera clock pairs measured since open (at least two once recording)."""

    def __enter__(self) -> Self:
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()
