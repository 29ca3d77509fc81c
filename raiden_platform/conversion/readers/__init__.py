"""Which reader opens which recording: chosen by the file's extension."""

from __future__ import annotations

from pathlib import Path

from raiden_platform.conversion.frames import CameraReader
from raiden_platform.conversion.readers.guard import GuardedReader
from raiden_platform.errors import EpisodeDataError

REALSENSE_SUFFIXES = (".db3", ".bag")
ZED_SUFFIXES = (".svo2", ".svo")


def open_reader(path: Path, *, zed_depth_mode: str = "NEURAL") -> CameraReader:
    """A reader for the recording at `path` (not yet opened; use it as a context manager;
    `needs_own_process` says whether to open it in this process at all).
    Whatever its SDK raises comes out as an EpisodeDataError naming the file (`guard`)."""
    if path.suffix in REALSENSE_SUFFIXES:
        from raiden_platform.conversion.readers.realsense_frames import RealSenseReader

        return GuardedReader(RealSenseReader(path), path, quiet_stderr=True)
    if path.suffix in ZED_SUFFIXES:
        from raiden_platform.conversion.readers.zed_reader import ZedReader

        return GuardedReader(ZedReader(path, depth_mode=zed_depth_mode), path)
    raise EpisodeDataError(
        f"{path}: no reader for {path.suffix or 'files without an extension'}"
        f" (known: {', '.join(REALSENSE_SUFFIXES + ZED_SUFFIXES)})",
        path=str(path),
    )


def needs_own_process(path: Path) -> bool:
    """Decoded by a child process of its own: a ZED file (the ZED SDK is known to crash after
    many files in one process), and a ROS1 `.bag` (librealsense's bag reader crashed the
    process with SIGSEGV now and then on a damaged copy of a real recording: the fuzz test).
    A child that dies is one EpisodeDataError naming the file."""
    return path.suffix in ZED_SUFFIXES or path.suffix == ".bag"


def needs_gpu(path: Path) -> bool:
    """Decoding takes one of the worker's GPU slots (the ZED SDK's depth)."""
    return path.suffix in ZED_SUFFIXES
