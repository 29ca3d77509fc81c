"""Conversion of one raw episode into its processed form (see `conversion.layout`).

Three steps, so an orchestrator can run the middle one per camera in parallel (or in its own
process, as a ZED needs):

    job = prepare(raw_dir, output_dir, options)   # checks inputs; job.up_to_date -> no-op
    extracted = {c: job.extract(c) for c in job.cameras}   # any order, any thread/process
    result = job.finish(extracted)                 # sync, align, write, rename into place

`convert_episode` does all three with a thread per camera. On any error the staging
directory is removed (`job.abandon()`), so nothing partial is ever visible.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from raiden_platform.conversion.sync import CameraSync, MissingPolicy

CONVERTER_VERSION = "1.0"

#: Called with (camera name, frames done so far) as frames are written.
ProgressCallback = Callable[[str, int], None]


@dataclass(frozen=True, slots=True)
class ConversionOptions:
    missing_policy: MissingPolicy = MissingPolicy.DROP
    png_compression: int = 1
    encode_threads: int = 0  # 0 = one per core
    max_robot_gap_ms: float = 50.0

    def parameters(self) -> dict[str, Any]:
        """What goes into the content address: options that change the output."""
        return {"missing_policy": self.missing_policy.value,
                "png_compression": self.png_compression,
                "max_robot_gap_ms": self.max_robot_gap_ms}  # fmt: skip


@dataclass(frozen=True, slots=True)
class ConversionResult:
    episode_id: str
    output_dir: Path
    conversion_key: str  # sha256 of (source manifest, converter version, parameters)
    skipped: bool  # the output was already up to date: nothing was done
    frames: int
    cameras: dict[str, CameraSync]
    seconds: float
    metadata: dict[str, Any] = field(default_factory=dict)  # the output's metadata.json


# --- API being written now (bodies land shortly; signatures are fixed) ---------------------
#
# class ExtractedCamera:            plain, JSON-serialisable, so a child process can return it
#     camera: str; frames: int; info: CameraInfo (as json); staging paths ...
#     def to_json(self) -> dict[str, Any]; @classmethod from_json(cls, data) -> ExtractedCamera
#
# class ConversionJob:
#     raw_dir: Path; output_dir: Path; episode_id: str; task: str; index: int
#     cameras: list[str]                # camera names, reference first
#     camera_types: dict[str, str]      # "sim" | "realsense" | "zed" (a ZED wants its own process)
#     conversion_key: str
#     up_to_date: bool                  # True: output exists with this key; finish() is a no-op
#     def extract(self, camera: str, progress: ProgressCallback | None = None) -> ExtractedCamera
#     def finish(self, extracted: dict[str, ExtractedCamera]) -> ConversionResult
#     def abandon(self) -> None         # remove the staging dir (idempotent)
#     def existing_result(self) -> ConversionResult   # when up_to_date
#
# def prepare(raw_dir: Path, output_dir: Path, options: ConversionOptions = ConversionOptions(),
#             *, force: bool = False) -> ConversionJob
#     Raises EpisodeDataError (raiden_platform.errors) naming the file for bad input.
# def convert_episode(raw_dir: Path, output_dir: Path, options: ConversionOptions = ...,
#                     *, force: bool = False, progress: ProgressCallback | None = None
#                     ) -> ConversionResult
# def extract_in_subprocess(job: ConversionJob, camera: str) -> ExtractedCamera   # for ZED
