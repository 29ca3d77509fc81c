"""Progress reports from a running flow to whoever started it in this process (`raiden process`
draws them with Rich). A context variable, not a parameter: flow parameters go to the API and
must be plain data, while Prefect copies the caller's context into every task thread."""

from __future__ import annotations

from contextvars import ContextVar
from typing import Protocol


class ProgressSink(Protocol):
    def episode_started(self, label: str, expected_frames: dict[str, int]) -> None:
        """Conversion of `label` begins; `expected_frames` per camera (from the recording)."""

    def frames_done(self, label: str, camera: str, done: int) -> None: ...

    def stage(self, label: str, stage: str) -> None: ...

    def bytes_sent(self, label: str, done: int, total: int) -> None: ...

    def episode_finished(self, label: str, outcome: str, detail: str) -> None: ...


class _Silent:
    def episode_started(self, label: str, expected_frames: dict[str, int]) -> None:
        pass

    def frames_done(self, label: str, camera: str, done: int) -> None:
        pass

    def stage(self, label: str, stage: str) -> None:
        pass

    def bytes_sent(self, label: str, done: int, total: int) -> None:
        pass

    def episode_finished(self, label: str, outcome: str, detail: str) -> None:
        pass


PROGRESS: ContextVar[ProgressSink | None] = ContextVar("raiden_progress", default=None)
SILENT: ProgressSink = _Silent()


def progress() -> ProgressSink:
    """The sink of whoever runs this flow in-process, or one that ignores everything."""
    return PROGRESS.get() or SILENT
