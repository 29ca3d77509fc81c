"""Robot samples streamed to disk during an episode, so a crash loses at most one flush
interval (0.5 s by default) of joint data.

The 100 Hz loop only appends to an in-memory buffer. A writer thread swaps the buffer out
every interval and writes it as one chunk file (`robot_chunks/chunk_000042.npz`, atomic and
fsync'd). At stop, or during recovery after a crash, the chunks are consolidated.
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path

import numpy as np
import numpy.typing as npt

from raiden_platform.atomic_files import write_with
from raiden_platform.pacing import HELPER_PRIORITY, try_realtime_priority

logger = logging.getLogger(__name__)

TIMESTAMPS = "timestamps"
CHUNK_GLOB = "chunk_*.npz"


class JointStream:
    def __init__(self, chunks_dir: Path, flush_interval_s: float = 0.5) -> None:
        self.chunks_dir = chunks_dir
        self.flush_interval_s = flush_interval_s
        chunks_dir.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._flush_lock = threading.Lock()
        self._timestamps: list[int] = []
        self._values: dict[str, list[npt.NDArray[np.float64]]] = {}
        self._chunk_index = 0
        self.samples_written = 0
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="joint-stream", daemon=True)
        self._thread.start()

    def append(self, t_ns: int, values: dict[str, npt.NDArray[np.float64]]) -> None:
        """Add one sample (called from the sampling loop; never blocks on disk)."""
        if self.error is not None:
            raise self.error
        with self._lock:
            self._timestamps.append(t_ns)
            for key, value in values.items():
                self._values.setdefault(key, []).append(value)

    def _run(self) -> None:
        try_realtime_priority(HELPER_PRIORITY)
        while not self._stop.wait(self.flush_interval_s):
            try:
                self.flush()
            except BaseException as exc:  # disk full, I/O error: the recorder must hear of it
                self.error = exc
                logger.error("joint stream to %s failed: %s", self.chunks_dir, exc)
                return

    def flush(self) -> None:
        # One flush at a time: two would share a chunk index and one chunk would be lost.
        with self._flush_lock:
            self._flush()

    def _flush(self) -> None:
        with self._lock:
            timestamps, self._timestamps = self._timestamps, []
            values, self._values = self._values, {}
        if not timestamps:
            return
        arrays = {TIMESTAMPS: np.asarray(timestamps, dtype=np.int64)}
        arrays |= {key: np.stack(samples) for key, samples in values.items()}
        path = self.chunks_dir / f"chunk_{self._chunk_index:06d}.npz"
        write_with(path, lambda handle: np.savez(handle, **arrays))  # type: ignore[arg-type]
        self._chunk_index += 1
        self.samples_written += len(timestamps)

    def close(self) -> None:
        """Stop the writer thread and write what is left. Raises the writer's error, if it had
        one (the recorder has reported it already; the caller keeps the episode incomplete)."""
        self._stop.set()
        self._thread.join()
        if self.error is not None:
            raise self.error
        self.flush()


def consolidate_chunks(chunks_dir: Path) -> dict[str, npt.NDArray[np.generic]]:
    """Every chunk, in order, concatenated per key. Chunks are written atomically, so each one
    on disk is whole; one that still fails to load (a damaged disk) is skipped with a warning."""
    parts: dict[str, list[npt.NDArray[np.generic]]] = {}
    for chunk in sorted(chunks_dir.glob(CHUNK_GLOB)):
        try:
            with np.load(chunk, allow_pickle=False) as data:
                loaded = {key: data[key] for key in data.files}
        except (OSError, ValueError) as exc:
            logger.warning("skipping unreadable joint chunk %s: %s", chunk, exc)
            continue
        for key, array in loaded.items():
            parts.setdefault(key, []).append(array)
    if not parts:
        return {}
    total = sum(len(a) for a in parts.get(TIMESTAMPS, []))
    # A key missing from some chunk cannot be aligned sample by sample: keep complete keys.
    return {
        key: np.concatenate(arrays)
        for key, arrays in parts.items()
        if sum(len(a) for a in arrays) == total
    }
