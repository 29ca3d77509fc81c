"""Extraction: one camera's recording decoded and every frame written as PNG, streaming.

The reader decodes on its own thread(s) while a shared pool encodes (cv2 releases the GIL,
so encoding uses every core); at most `max_in_flight` frames are held in memory per camera.
Frames are written under the job's scratch directory by position in the recording; the
assembly step later links the ones the sync grid keeps to their final names. Each file's
sha256 is taken from the bytes in memory, so the manifest needs no second read.

The result is plain JSON, so a child process can do the extraction (a ZED needs that).
"""

from __future__ import annotations

import hashlib
import json
import threading
import time
from collections.abc import Callable
from concurrent.futures import Executor, Future, wait
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from raiden_platform.conversion.frames import CameraFrame, CameraInfo, CameraReader
from raiden_platform.conversion.layout import frame_file
from raiden_platform.conversion.writers import encode_png
from raiden_platform.errors import EpisodeDataError

INDEX_FILE = "index.json"
SOURCE_TIMES_FILE = "source_timestamps.npy"
FRAME_NUMBERS_FILE = "frame_numbers.npy"
COLOR = "rgb"
DEPTH = "depth"


@dataclass(frozen=True, slots=True)
class ExtractedCamera:
    camera: str
    frames: int
    scratch_dir: str  # rgb/, depth/, index.json, source_timestamps.npy, frame_numbers.npy
    info: dict[str, Any]  # CameraInfo as JSON (intrinsics before rotation)
    rotation_deg: int
    frames_without_depth: int
    seconds: float

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> ExtractedCamera:
        return cls(**data)

    def source_timestamps(self) -> npt.NDArray[np.int64]:
        return np.asarray(np.load(Path(self.scratch_dir) / SOURCE_TIMES_FILE), dtype=np.int64)

    def frame_numbers(self) -> npt.NDArray[np.int64]:
        return np.asarray(np.load(Path(self.scratch_dir) / FRAME_NUMBERS_FILE), dtype=np.int64)

    def file_index(self) -> dict[str, list[list[Any]]]:
        """Per kind ("rgb", "depth"): [bytes, sha256] of each frame by position."""
        data: dict[str, list[list[Any]]] = json.loads(
            (Path(self.scratch_dir) / INDEX_FILE).read_text()
        )
        return data


def info_to_json(info: CameraInfo) -> dict[str, Any]:
    data = asdict(info)
    data["color"] = asdict(info.color)
    return data


def _encode(
    path: Path, image: npt.NDArray[Any], rgb: bool, compression: int, rotate: bool
) -> tuple[int, str]:
    if rotate:  # mounted upside down: a 180-degree turn (cv2: no GIL, no strided copy)
        image = cv2.flip(image, -1)
    return _write(path, encode_png(image, rgb=rgb, compression=compression))


def _encode_color(
    path: Path, frame: CameraFrame, compression: int, rotate: bool
) -> tuple[int, str]:
    # On a pool thread: decoding a kept PNG (`frame.color`) runs in parallel too.
    return _encode(path, _decoded(frame, "colour", lambda: frame.color), True, compression, rotate)


def _encode_depth(
    path: Path, frame: CameraFrame, compression: int, rotate: bool
) -> tuple[int, str]:
    depth = _decoded(frame, "depth", lambda: frame.depth_mm)  # a kept PNG is decoded here
    assert depth is not None
    return _encode(path, depth, False, compression, rotate)


def _decoded(frame: CameraFrame, kind: str, decode: Callable[[], Any]) -> Any:
    try:
        return decode()
    except ValueError as exc:  # the recording's PNG does not decode: its path is added above
        raise EpisodeDataError(
            f"frame {frame.frame_number}: its {kind} PNG does not decode ({exc})", path=""
        ) from None


def _write(path: Path, data: bytes) -> tuple[int, str]:
    path.write_bytes(data)
    return len(data), hashlib.sha256(data).hexdigest()


class _Bounded:
    """Submits to a shared pool with at most `limit` of this camera's frames in flight."""

    def __init__(self, pool: Executor, limit: int) -> None:
        self._pool = pool
        self._slots = threading.BoundedSemaphore(limit)

    def submit(self, fn: Callable[..., tuple[int, str]], *args: Any) -> Future[tuple[int, str]]:
        self._slots.acquire()
        future = self._pool.submit(fn, *args)
        future.add_done_callback(lambda _: self._slots.release())
        return future


def extract_camera(
    camera: str,
    reader: CameraReader,
    scratch_dir: Path,
    pool: Executor,
    *,
    compression: int,
    rotate_180: bool,
    keep_source_png: bool = True,
    max_in_flight: int = 16,
    progress: Callable[[int], None] | None = None,
) -> ExtractedCamera:
    """Every frame of `reader` written under `scratch_dir` (see the module doc). With
    `keep_source_png`, a frame the reader kept as the recording's PNG (`color_png`,
    `depth_png`: already our output format) is written as stored unless it must be rotated
    (same pixels, no decode and no encode)."""
    started = time.perf_counter()
    (scratch_dir / COLOR).mkdir(parents=True, exist_ok=True)
    (scratch_dir / DEPTH).mkdir(parents=True, exist_ok=True)
    bounded = _Bounded(pool, max_in_flight)
    times: list[int] = []
    numbers: list[int] = []
    color_files: list[Future[tuple[int, str]]] = []
    depth_files: list[Future[tuple[int, str]]] = []
    try:
        info, without_depth = _read_all(
            camera,
            reader,
            scratch_dir,
            bounded,
            _Encoding(compression, rotate_180, keep_source_png),
            progress,
            times,
            numbers,
            color_files,
            depth_files,
        )
    except BaseException:
        # Let in-flight writes finish, so nothing writes into a directory being removed.
        for future in color_files + depth_files:
            future.cancel()
        wait(color_files + depth_files)
        raise
    if not times:
        raise EpisodeDataError(f"camera {camera!r}: the recording holds no frames", path="")
    wait(color_files + depth_files)  # all written (or failed) before the first error is raised
    index = {
        COLOR: [list(f.result()) for f in color_files],
        DEPTH: [list(f.result()) for f in depth_files],
    }
    (scratch_dir / INDEX_FILE).write_text(json.dumps(index))
    np.save(scratch_dir / SOURCE_TIMES_FILE, np.asarray(times, dtype=np.int64))
    np.save(scratch_dir / FRAME_NUMBERS_FILE, np.asarray(numbers, dtype=np.int64))
    return ExtractedCamera(
        camera=camera,
        frames=len(times),
        scratch_dir=str(scratch_dir),
        info=info_to_json(info),
        rotation_deg=180 if rotate_180 else 0,
        frames_without_depth=without_depth,
        seconds=time.perf_counter() - started,
    )


@dataclass(frozen=True, slots=True)
class _Encoding:
    compression: int
    rotate: bool
    keep_source_png: bool


def _read_all(
    camera: str,
    reader: CameraReader,
    scratch_dir: Path,
    bounded: _Bounded,
    encoding: _Encoding,
    progress: Callable[[int], None] | None,
    times: list[int],
    numbers: list[int],
    color_files: list[Future[tuple[int, str]]],
    depth_files: list[Future[tuple[int, str]]],
) -> tuple[CameraInfo, int]:
    """Decode every frame and hand it to the encoders; also counts frames without depth."""
    without_depth = 0
    with reader:
        info = reader.info
        blank: npt.NDArray[np.uint16] | None = None
        for position, frame in enumerate(reader.frames()):
            _check_shape(camera, reader, frame, info)
            name = frame_file(position)
            # A stored PNG that needs no change is the output file (same pixels, no codec).
            kept = encoding.keep_source_png and not encoding.rotate
            color_path = scratch_dir / COLOR / name
            if kept and frame.color_png is not None:
                color_files.append(bounded.submit(_write, color_path, frame.color_png))
            else:
                color_files.append(
                    bounded.submit(
                        _encode_color, color_path, frame, encoding.compression, encoding.rotate
                    )
                )
            if info.has_depth:
                depth_path = scratch_dir / DEPTH / name
                if kept and frame.depth_png is not None:
                    depth_files.append(bounded.submit(_write, depth_path, frame.depth_png))
                elif frame.depth is None and frame.depth_png is None:
                    without_depth += 1  # keep the frame; its depth is all "invalid"
                    if blank is None:
                        blank = np.zeros((info.color.height, info.color.width), np.uint16)
                    depth_files.append(
                        bounded.submit(
                            _encode, depth_path, blank, False, encoding.compression, False
                        )
                    )
                else:
                    depth_files.append(
                        bounded.submit(
                            _encode_depth, depth_path, frame, encoding.compression, encoding.rotate
                        )
                    )
            times.append(frame.timestamp_ns)
            numbers.append(frame.frame_number)
            if progress is not None:
                progress(position + 1)
    return info, without_depth


def _check_shape(camera: str, reader: CameraReader, frame: CameraFrame, info: CameraInfo) -> None:
    size = (info.color.height, info.color.width)
    depth_size = frame.depth_size
    if frame.color_size != size or (depth_size is not None and depth_size != size):
        raise EpisodeDataError(
            f"camera {camera!r}: frame {frame.frame_number} is {frame.color_size}, the "
            f"stream says {size}",
            path=str(getattr(reader, "path", "")),
        )
