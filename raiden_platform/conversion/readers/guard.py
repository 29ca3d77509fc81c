"""Every exception a camera SDK or container library raises inside a reader becomes one
`EpisodeDataError` naming the file (and the frame after which it came, where one was read):
pyrealsense2's bare `RuntimeError`s ("Requested extrinsics are not available!"), sqlite3,
mcap, zlib, struct, numpy, OpenCV. The caller then reports one line and removes what it
staged, instead of a traceback."""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator
from pathlib import Path

from raiden_platform.conversion.frames import CameraFrame, CameraInfo, CameraReader
from raiden_platform.conversion.readers.native_stderr import quiet_native_stderr
from raiden_platform.errors import EpisodeDataError

logger = logging.getLogger(__name__)


def as_data_error(path: Path, exc: BaseException, frame: int | None = None) -> EpisodeDataError:
    """`exc` (raised reading `path`) as one line naming the file."""
    if isinstance(exc, EpisodeDataError):
        return exc
    logger.debug("reading %s failed", path, exc_info=exc)
    where = f" after frame {frame}" if frame is not None else ""
    detail = str(exc).strip().splitlines()[0] if str(exc).strip() else "no message"
    return EpisodeDataError(
        f"{path}: unreadable{where} ({type(exc).__name__}: {detail})", path=str(path)
    )


class GuardedReader:
    """A `CameraReader` whose SDK and container errors are EpisodeDataErrors."""

    def __init__(self, reader: CameraReader, path: Path, *, quiet_stderr: bool = False) -> None:
        self._reader = reader
        self.path = path
        self.last_frame: int | None = None
        self._quiet = contextlib.ExitStack()
        self._quiet_stderr = quiet_stderr

    def __enter__(self) -> GuardedReader:
        if self._quiet_stderr:  # until close(): the SDK prints while frames are read, too
            self._quiet.enter_context(quiet_native_stderr())
        try:
            self._reader.__enter__()
        except Exception as exc:
            self._close_quietly()
            raise as_data_error(self.path, exc) from exc
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def info(self) -> CameraInfo:
        try:
            return self._reader.info
        except Exception as exc:
            raise as_data_error(self.path, exc) from exc

    def frames(self) -> Iterator[CameraFrame]:
        try:
            for frame in self._reader.frames():
                self.last_frame = frame.frame_number
                yield frame
        except GeneratorExit:
            raise
        except Exception as exc:
            raise as_data_error(self.path, exc, self.last_frame) from exc

    def close(self) -> None:
        try:
            self._reader.close()
        except Exception as exc:  # the frames are out or the error is reported already
            logger.debug("closing %s: %s", self.path, exc)
        finally:
            self._quiet.close()

    def _close_quietly(self) -> None:
        try:
            self._reader.close()
        except Exception as exc:
            logger.debug("closing %s after a failed open: %s", self.path, exc)
        finally:
            self._quiet.close()
