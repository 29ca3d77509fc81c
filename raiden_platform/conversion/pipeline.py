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

import hashlib
import json
import logging
import os
import shutil
import threading
import time
import uuid
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from raiden_platform.atomic_files import fsync_dir
from raiden_platform.clocks import ClockFit, fit_clock, host_clock
from raiden_platform.conversion import layout
from raiden_platform.conversion.assemble import assemble
from raiden_platform.conversion.extract import ExtractedCamera, extract_camera
from raiden_platform.conversion.extract_process import extract_in_child
from raiden_platform.conversion.inputs import (
    RawEpisode,
    RobotArrays,
    load_raw_episode,
    load_robot_data,
)
from raiden_platform.conversion.readers import needs_gpu, needs_own_process, open_reader
from raiden_platform.conversion.sync import CameraSync, MissingPolicy
from raiden_platform.errors import EpisodeDataError
from raiden_platform.upstream_episode import choose_reference

logger = logging.getLogger(__name__)
SCRATCH_DIR = ".scratch"  # inside the staging dir: frames by recording position

CONVERTER_VERSION = "1.3"  # 1.3: grasp-site poses, extrinsics, calibration

#: Called with (camera name, frames done so far) as frames are written.
ProgressCallback = Callable[[str, int], None]


@dataclass(frozen=True, slots=True)
class ConversionOptions:
    missing_policy: MissingPolicy = MissingPolicy.DROP
    png_compression: int = 1
    #: Write PNGs the recording stores as they are where nothing changes them (lossless).
    keep_source_png: bool = True
    encode_threads: int = 0  # 0 = one per core
    max_robot_gap_ms: float = 50.0
    zed_depth_mode: str = "NEURAL"  # the ZED SDK's depth mode for conversion

    def parameters(self) -> dict[str, Any]:
        """What goes into the content address: options that change the output."""
        return {
            "missing_policy": self.missing_policy.value,
            "png_compression": self.png_compression,
            "keep_source_png": self.keep_source_png,
            "max_robot_gap_ms": self.max_robot_gap_ms,
            "zed_depth_mode": self.zed_depth_mode,
        }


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


def conversion_key(source_manifest_sha256: str, options: ConversionOptions) -> str:
    """The content address of an output: same raw content, converter and parameters -> same key."""
    identity = {
        "source": source_manifest_sha256,
        "converter": CONVERTER_VERSION,
        "parameters": options.parameters(),
    }
    return hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()


def _current_key(output_dir: Path) -> str | None:
    """The key of a complete output at `output_dir` (a manifest is its commit marker)."""
    if not (output_dir / layout.MANIFEST_FILE).is_file():
        return None
    try:
        key = json.loads((output_dir / layout.METADATA_FILE).read_text()).get("conversion_key")
    except (OSError, ValueError):
        return None
    return key if isinstance(key, str) else None


def _remove_leftovers(output_dir: Path, older_than_s: float) -> None:
    """Staging dirs of crashed runs and replaced outputs an interrupted swap left behind."""
    parent = output_dir.parent
    if not parent.is_dir():
        return
    now = time.time()
    for prefix in (layout.STAGING_PREFIX, layout.REPLACED_PREFIX):
        for leftover in parent.glob(f"{prefix}{output_dir.name}-*"):
            if prefix == layout.REPLACED_PREFIX or now - leftover.stat().st_mtime > older_than_s:
                logger.info("removing %s, left by an interrupted conversion", leftover)
                shutil.rmtree(leftover, ignore_errors=True)


class ConversionJob:
    """One episode's conversion in progress (see the module doc for the three steps)."""

    def __init__(
        self,
        raw: RawEpisode,
        robot: RobotArrays,
        output_dir: Path,
        options: ConversionOptions,
        up_to_date: bool,
    ) -> None:
        self.raw = raw
        self.robot = robot  # loaded and checked once, by prepare()
        self.raw_dir = raw.raw_dir
        self.output_dir = output_dir
        self.options = options
        self.episode_id = str(raw.metadata.episode_id)
        self.task = raw.metadata.task_name
        self.index = raw.metadata.episode_index
        self.cameras = list(raw.camera_files)
        self.camera_types = {c: str(raw.camera_configs[c].get("type", "")) for c in self.cameras}
        self.conversion_key = conversion_key(raw.manifest_sha256, options)
        self.up_to_date = up_to_date
        self.staging = (
            output_dir.parent / f"{layout.STAGING_PREFIX}{output_dir.name}-{uuid.uuid4().hex[:8]}"
        )
        self._started = time.perf_counter()
        self._pool: ThreadPoolExecutor | None = None
        self._lock = threading.Lock()

    def __repr__(self) -> str:
        return f"ConversionJob({self.task}/{self.index:04d}, {self.episode_id[:8]})"

    def own_process(self, camera: str) -> bool:
        return needs_own_process(self.raw.camera_files[camera])

    def uses_gpu(self, camera: str) -> bool:
        return needs_gpu(self.raw.camera_files[camera])

    def scratch_dir(self, camera: str) -> Path:
        return self.staging / SCRATCH_DIR / camera

    def _encoder_pool(self) -> ThreadPoolExecutor:
        with self._lock:
            if self._pool is None:
                threads = self.options.encode_threads or os.cpu_count() or 2
                self._pool = ThreadPoolExecutor(threads, thread_name_prefix="png")
            return self._pool

    def extract(self, camera: str, progress: ProgressCallback | None = None) -> ExtractedCamera:
        """Decode and encode one camera into the scratch area (safe to run per thread)."""
        path = self.raw.camera_files[camera]
        config = self.raw.camera_configs[camera]
        reader = open_reader(path, zed_depth_mode=self.options.zed_depth_mode)
        report = None if progress is None else (lambda done: progress(camera, done))
        try:
            return extract_camera(
                camera,
                reader,
                self.scratch_dir(camera),
                self._encoder_pool(),
                compression=self.options.png_compression,
                rotate_180=bool(config.get("upside_down", False)),
                keep_source_png=self.options.keep_source_png,
                progress=report,
            )
        except EpisodeDataError as exc:
            if exc.path:
                raise
            raise EpisodeDataError(f"{path}: {exc}", path=str(path)) from exc

    def finish(self, extracted: dict[str, ExtractedCamera]) -> ConversionResult:
        """Sync, align and write the rest, then rename the staging dir into place."""
        if self.up_to_date:
            return self.existing_result()
        try:
            if self.raw.reference_candidates:
                self.raw = _upstream_reference(self.raw, extracted)
            assembled = assemble(
                self.raw,
                self.robot,
                extracted,
                self.staging,
                parameters=self.options.parameters(),
                conversion_key=self.conversion_key,
                converter_version=CONVERTER_VERSION,
                policy=self.options.missing_policy,
                max_gap_ns=round(self.options.max_robot_gap_ms * 1e6),
            )
            shutil.rmtree(self.staging / SCRATCH_DIR)
            self._commit()
        except BaseException:
            self.abandon()
            raise
        self._shutdown()
        return ConversionResult(
            episode_id=self.episode_id,
            output_dir=self.output_dir,
            conversion_key=self.conversion_key,
            skipped=False,
            frames=assembled.frames,
            cameras=dict(assembled.sync.cameras),
            seconds=time.perf_counter() - self._started,
            metadata=assembled.metadata,
        )

    def _commit(self) -> None:
        # Data first, then the rename: after a power cut the output is whole or absent.
        os.sync()
        replaced = None
        if self.output_dir.exists():
            replaced = (
                self.output_dir.parent
                / f"{layout.REPLACED_PREFIX}{self.output_dir.name}-{uuid.uuid4().hex[:8]}"
            )
            self.output_dir.rename(replaced)
        self.staging.rename(self.output_dir)
        fsync_dir(self.output_dir.parent)
        if replaced is not None:
            shutil.rmtree(replaced, ignore_errors=True)

    def existing_result(self) -> ConversionResult:
        metadata = json.loads((self.output_dir / layout.METADATA_FILE).read_text())
        cameras = {name: CameraSync(**stats) for name, stats in metadata["sync"]["cameras"].items()}
        return ConversionResult(
            episode_id=self.episode_id,
            output_dir=self.output_dir,
            conversion_key=self.conversion_key,
            skipped=True,
            frames=int(metadata["frame_count"]),
            cameras=cameras,
            seconds=time.perf_counter() - self._started,
            metadata=metadata,
        )

    def abandon(self) -> None:
        """Remove everything this job wrote (idempotent); the previous output stays."""
        self._shutdown()
        shutil.rmtree(self.staging, ignore_errors=True)

    def _shutdown(self) -> None:
        with self._lock:
            if self._pool is not None:
                self._pool.shutdown(wait=True)
                self._pool = None


def _host_fit(raw: RawEpisode, camera: str, extracted: ExtractedCamera) -> ClockFit | None:
    """The camera's clock as a fit to host time (None: on its own clock, with no samples)."""
    if extracted.info["clock"] == "host":
        return host_clock()
    samples = raw.metadata.clock_offset_samples.get(camera)
    return fit_clock([(int(h), int(c)) for h, c in samples]) if samples else None


def _upstream_reference(raw: RawEpisode, extracted: dict[str, ExtractedCamera]) -> RawEpisode:
    """An imported episode's reference camera by upstream's rule (§3.3): the first camera in
    its converter's order whose first frame, on host time, is after 2020."""
    first: dict[str, int | None] = {}
    for camera, cam in extracted.items():
        times, fit = cam.source_timestamps(), _host_fit(raw, camera, cam)
        first[camera] = int(fit.to_host(times[:1])[0]) if fit and len(times) else None
    chosen = choose_reference(list(raw.reference_candidates), first)
    logger.info("%s: reference camera %s (upstream's rule)", raw.raw_dir, chosen)
    return raw.with_reference(chosen)


def extract_in_subprocess(
    job: ConversionJob, camera: str, progress: ProgressCallback | None = None
) -> ExtractedCamera:
    """`job.extract(camera)` in a fresh child process (for readers whose SDK must not be
    reused, as the ZED's)."""
    report = None if progress is None else (lambda done: progress(camera, done))
    return extract_in_child(
        job.raw.camera_files[camera],
        camera,
        job.scratch_dir(camera),
        compression=job.options.png_compression,
        rotate_180=bool(job.raw.camera_configs[camera].get("upside_down", False)),
        keep_source_png=job.options.keep_source_png,
        zed_depth_mode=job.options.zed_depth_mode,
        threads=job.options.encode_threads or os.cpu_count() or 2,
        progress=report,
    )


def prepare(
    raw_dir: Path,
    output_dir: Path,
    options: ConversionOptions | None = None,
    *,
    force: bool = False,
    leftover_age_s: float = 3600.0,
) -> ConversionJob:
    """Check the raw episode and decide whether there is anything to do. Raises
    EpisodeDataError naming the file for bad input; writes nothing."""
    options = options or ConversionOptions()
    raw = load_raw_episode(raw_dir)
    robot = load_robot_data(raw)  # fail fast, before any frame is decoded
    _remove_leftovers(output_dir, leftover_age_s)
    key = conversion_key(raw.manifest_sha256, options)
    up_to_date = not force and _current_key(output_dir) == key
    return ConversionJob(raw, robot, output_dir, options, up_to_date)


def convert_episode(
    raw_dir: Path,
    output_dir: Path,
    options: ConversionOptions | None = None,
    *,
    force: bool = False,
    progress: ProgressCallback | None = None,
) -> ConversionResult:
    """Convert one episode, every camera in parallel; a no-op when the output is up to date."""
    job = prepare(raw_dir, output_dir, options, force=force)
    if job.up_to_date:
        return job.existing_result()
    try:
        with ThreadPoolExecutor(len(job.cameras), thread_name_prefix="camera") as cameras:
            futures = {
                camera: cameras.submit(extract_in_subprocess, job, camera, progress)
                if job.own_process(camera)
                else cameras.submit(job.extract, camera, progress)
                for camera in job.cameras
            }
            extracted = {camera: future.result() for camera, future in futures.items()}
    except BaseException:
        job.abandon()
        raise
    return job.finish(extracted)
