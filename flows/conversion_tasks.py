"""The work of `process-episode` as Prefect tasks: prepare, extract each camera (a ZED in its
own process, under the GPU limit), align and write (`finish`), validate. Each is a thin call
into `raiden_platform.conversion`; none touches the database."""

from __future__ import annotations

from pathlib import Path

from prefect import task
from prefect.concurrency.sync import concurrency

from flows.progress import progress
from raiden_platform.conversion.extract import ExtractedCamera
from raiden_platform.conversion.pipeline import (
    ConversionJob,
    ConversionOptions,
    ConversionResult,
    extract_in_subprocess,
    prepare,
)
from raiden_platform.conversion.validation import (
    ValidationReport,
    ValidationThresholds,
    validate_episode,
)

ZED_TAG = "zed-gpu"
#: How long a ZED conversion waits for a GPU slot before it gives up (and the run fails).
GPU_WAIT_S = 6 * 3600.0


def gpu_limit_name(host: str) -> str:
    """The per-worker GPU limit: `zed-gpu-<host>` (lower case, dots as dashes)."""
    return f"{ZED_TAG}-{host.lower().replace('.', '-')}"


@task(name="prepare", task_run_name="prepare-{label}", persist_result=False)
def prepare_conversion(
    raw_dir: Path,
    output_dir: Path,
    options: ConversionOptions,
    *,
    force: bool,
    leftover_age_s: float,
    label: str,
) -> ConversionJob:
    """Check the raw episode (EpisodeDataError names a bad file) and whether it is up to date.
    Staging dirs older than `leftover_age_s` (the claim TTL: their worker is gone) go."""
    return prepare(raw_dir, output_dir, options, force=force, leftover_age_s=leftover_age_s)


@task(name="convert-camera", task_run_name="convert-{camera}-{label}", persist_result=False)
def convert_camera(
    job: ConversionJob, camera: str, *, label: str, gpu_limit: str | None
) -> ExtractedCamera:
    """Decode one camera and encode its frames. A camera whose SDK must not be reused (ZED) is
    decoded by a fresh process while holding one slot of the worker's GPU limit."""
    sink = progress()

    def report(name: str, done: int) -> None:
        sink.frames_done(label, name, done)

    if not job.own_process(camera):
        return job.extract(camera, report)
    if gpu_limit is None:
        return extract_in_subprocess(job, camera, report)
    with concurrency(gpu_limit, occupy=1, strict=True, timeout_seconds=GPU_WAIT_S):
        return extract_in_subprocess(job, camera, report)


@task(name="align", task_run_name="align-{label}", persist_result=False)
def align_and_write(
    job: ConversionJob, extracted: dict[str, ExtractedCamera], *, label: str
) -> ConversionResult:
    """Sync the cameras, align the joints, write the processed episode and rename it in."""
    return job.finish(extracted)


@task(name="validate", task_run_name="validate-{label}", persist_result=False)
def validate(
    raw_dir: Path, processed_dir: Path, thresholds: ValidationThresholds, *, label: str
) -> ValidationReport:
    return validate_episode(raw_dir, processed_dir, thresholds)
