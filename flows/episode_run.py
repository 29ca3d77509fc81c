"""The stages of `process-episode` on one claimed episode: convert (a task per camera, in
parallel; a ZED in its own process under the worker's GPU limit), align, validate, upload.

Every stage moves the episode through the state machine (converting, converted, validated,
uploaded) and records a `processing_runs` row with the flow run's id. Bad input and failed
blocking checks mark the episode failed with the reason and are not retried; an upload that
cannot reach the store is retried with backoff and, when it still fails, leaves the episode
`validated` for a later sweep.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from prefect import get_run_logger
from prefect.futures import wait

from flows import bookkeeping as db
from flows.artifacts import EpisodeSummary, publish_checks, publish_location, publish_summary
from flows.context import (
    FlowContext,
    worker_host,
)
from flows.conversion_tasks import (
    ZED_TAG,
    align_and_write,
    convert_camera,
    gpu_limit_name,
    prepare_conversion,
    validate,
)
from flows.limits import ensure_gpu_limit
from flows.progress import progress
from flows.raw_fetch import RawSource, find_raw
from flows.retry import db_retry_options, upload_retry_options
from flows.upload import TreeToUpload, manifest_files, upload_episode
from raiden_platform import episode as layout
from raiden_platform.conversion import pipeline
from raiden_platform.conversion.extract import ExtractedCamera
from raiden_platform.conversion.pipeline import ConversionJob
from raiden_platform.db.processing import EpisodeWork
from raiden_platform.db.runs import CheckRecord, RunOutcome, Stage
from raiden_platform.db.states import FileKind, ProcessingState
from raiden_platform.errors import (
    ChecksumMismatchError,
    ConcurrentUpdateError,
    EpisodeDataError,
    StorageError,
)
from raiden_platform.upstream_episode import raw_files_dir


class BlockingChecksFailed(Exception):
    """Validation found failed `error` checks: the episode is not uploaded."""


def run_name(work: EpisodeWork) -> str:
    return f"{work.task}-{work.index:04d}-{str(work.episode_id)[:8]}"


class EpisodeRun:
    """One run of the stages on one claimed episode (driven by `process_episode`)."""

    def __init__(
        self,
        ctx: FlowContext,
        work: EpisodeWork,
        worker: str,
        flow_run_id: str | None,
        *,
        reconvert: bool,
    ) -> None:
        self.ctx = ctx
        self.work = work
        self.worker = worker
        self.flow_run_id = flow_run_id
        self.reconvert = reconvert
        self.label = work.label
        self.logger = get_run_logger()
        settings = ctx.settings
        self.db_options = db_retry_options(settings.db_retries, settings.db_retry_delay_s)
        self.upload_options = upload_retry_options(
            settings.upload_retries, settings.upload_retry_delay_s
        )
        self.options = settings.conversion_options()
        self.thresholds = settings.validation
        self.run_id: int | None = None  # the stage run now open
        self.raw: RawSource | None = None  # where the raw episode is read, once found
        self.extracted: dict[str, ExtractedCamera] = {}
        self.job: ConversionJob | None = None
        self.summary = EpisodeSummary(
            work.episode_id, self.label, "queued", converter_version=pipeline.CONVERTER_VERSION,
            web_url=settings.web_url,
        )  # fmt: skip

    # --- bookkeeping -------------------------------------------------------------------------

    def begin(self, stage: Stage, state: ProcessingState | None, **parameters: Any) -> None:
        progress().stage(self.label, stage.value)
        self.run_id = db.begin_stage.with_options(**self.db_options)(
            self.ctx.sessions,
            self.work,
            self.worker,
            stage,
            state=state,
            flow_run_id=self.flow_run_id,
            converter_version=pipeline.CONVERTER_VERSION,
            parameters=parameters,
            label=self.label,
        )

    def end(self, stage: Stage, end: db.StageEnd) -> None:
        db.end_stage.with_options(**self.db_options)(
            self.ctx.sessions, self.work, self.worker, stage, db.opaque(end), label=self.label
        )
        self.run_id = None

    @contextmanager
    def timed(self, stage: Stage) -> Iterator[None]:
        started = time.perf_counter()
        yield
        self.summary.stage_seconds[stage.value] = time.perf_counter() - started

    # --- stages ------------------------------------------------------------------------------

    @property
    def raw_dir(self) -> Path:
        return self.raw.directory if self.raw is not None else self.ctx.raw_dir(self.work)

    def convert(self) -> ConversionJob:
        output_dir = self.ctx.processed_dir(self.work)
        # This worker's copy of the raw episode, or a verified one from the store (before the
        # stage: an episode that is not in the store yet is given back still `queued`).
        self.raw = find_raw(self.ctx, self.work, self.upload_options, label=self.label)
        self.begin(
            Stage.CONVERT,
            ProcessingState.CONVERTING,
            reconvert=self.reconvert,
            options=self.options.parameters(),
        )
        assert self.run_id is not None
        job = prepare_conversion(
            self.raw.directory,
            output_dir,
            self.options,
            force=self.reconvert,
            leftover_age_s=self.ctx.settings.claim_ttl_s,
            label=self.label,
        )
        self.job = job
        self.summary.cameras = list(job.cameras)
        self.summary.conversion_key = job.conversion_key
        if job.up_to_date:
            self.logger.info("%s is already converted (key %s)", self.label, job.conversion_key)
            self.end(
                Stage.CONVERT,
                db.StageEnd(
                    self.run_id,
                    RunOutcome.SKIPPED,
                    parameters={"up_to_date": True, **self.raw.parameters()},
                ),
            )
            self.extracted = {}
            return job
        expected = job.raw.metadata.camera_frames
        progress().episode_started(self.label, {c: int(expected.get(c, 0)) for c in job.cameras})
        gpu = gpu_limit_name(worker_host())
        if any(job.uses_gpu(c) for c in job.cameras):
            ensure_gpu_limit(gpu, self.ctx.settings.zed_gpu_slots)
        futures = {}
        for camera in job.cameras:
            own = job.uses_gpu(camera)  # a ZED: a GPU slot (a .bag's own process takes none)
            runner = convert_camera.with_options(tags=[ZED_TAG] if own else [])
            futures[camera] = runner.submit(
                job, camera, label=self.label, gpu_limit=gpu if own else None
            )
        wait(list(futures.values()))
        try:
            self.extracted = {camera: future.result() for camera, future in futures.items()}
        except BaseException:
            job.abandon()
            raise
        frames = {camera: e.frames for camera, e in self.extracted.items()}
        self.end(
            Stage.CONVERT,
            db.StageEnd(
                self.run_id,
                RunOutcome.COMPLETED,
                parameters={"frames": frames, **self.raw.parameters()},
            ),
        )
        return job

    def align(self, job: ConversionJob) -> None:
        self.begin(Stage.ALIGN, None, conversion_key=job.conversion_key)
        assert self.run_id is not None
        result = align_and_write(job, self.extracted, label=self.label)
        self.summary.frames = result.frames
        sync = {
            name: {"missing": s.missing, "max_error_ms": round(s.max_error_ns / 1e6, 3)}
            for name, s in result.cameras.items()
        }
        files = manifest_files(result.output_dir)
        columns = {
            "processed_path": layout.relative_to_data(self.ctx.data_dir, result.output_dir),
            "processed_frame_count": result.frames,
            "converter_version": pipeline.CONVERTER_VERSION,
        }
        self.end(
            Stage.ALIGN,
            db.StageEnd(
                self.run_id,
                RunOutcome.SKIPPED if result.skipped else RunOutcome.COMPLETED,
                state=ProcessingState.CONVERTED,
                columns=columns,
                files={FileKind.PROCESSED: files},
                parameters={
                    "frames": result.frames,
                    "seconds": round(result.seconds, 3),
                    "sync": sync,
                },
            ),
        )

    def validate(self) -> None:
        self.begin(Stage.VALIDATE, None, thresholds=self.thresholds.model_dump())
        assert self.run_id is not None
        report = validate(
            self.raw_dir,
            self.ctx.processed_dir(self.work),
            self.thresholds,
            label=self.label,
        )
        checks = [
            CheckRecord(c.name, c.passed, c.severity, c.measured_value, c.threshold, c.message)
            for c in report.checks
        ]
        publish_checks(self.work.episode_id, self.label, checks)
        self.summary.checks_passed = sum(c.passed for c in checks)
        self.summary.checks_failed = [c.name for c in checks if not c.passed]
        if not report.passed:
            reason = "; ".join(f"{c.name}: {c.message}" for c in report.blocking)
            error = f"validation failed: {reason}"
            self.end(
                Stage.VALIDATE,
                db.StageEnd(
                    self.run_id,
                    RunOutcome.FAILED,
                    error=error,
                    state=ProcessingState.FAILED,
                    columns={"error": error, "claimed_by": None, "claimed_at": None},
                    checks=checks,
                    parameters={"summary": report.summary()},
                ),
            )
            raise BlockingChecksFailed(error)
        self.end(
            Stage.VALIDATE,
            db.StageEnd(
                self.run_id,
                RunOutcome.COMPLETED,
                state=ProcessingState.VALIDATED,
                checks=checks,
                parameters={"summary": report.summary()},
            ),
        )

    def upload(self) -> None:
        ctx, work = self.ctx, self.work
        uri = ctx.episode_uri(work)
        self.begin(Stage.UPLOAD, None, uri=uri)
        assert self.run_id is not None
        raw_dir, processed_dir = self.raw_dir, ctx.processed_dir(work)
        raw_files = manifest_files(raw_dir)
        trees = {
            "raw": TreeToUpload(
                raw_files_dir(raw_dir), ctx.key_prefix(work, "raw"), raw_files, raw_dir
            ),
            "processed": TreeToUpload(
                processed_dir, ctx.key_prefix(work, "processed"), manifest_files(processed_dir)
            ),
        }
        sent = upload_episode.with_options(**self.upload_options)(
            ctx.store, db.opaque(trees), label=self.label
        )
        self.summary.uri = uri
        self.summary.uploaded = (sent.sent, sent.skipped, sent.bytes_sent)
        self.end(
            Stage.UPLOAD,
            db.StageEnd(
                self.run_id,
                RunOutcome.COMPLETED if sent.sent else RunOutcome.SKIPPED,
                state=ProcessingState.UPLOADED,
                columns={"s3_uri": uri, "claimed_by": None, "claimed_at": None},
                files={FileKind.RAW: raw_files},
                uploads={
                    FileKind.RAW: sent.keys["raw"],
                    FileKind.PROCESSED: sent.keys["processed"],
                },
                parameters={
                    "sent": sent.sent,
                    "skipped": sent.skipped,
                    "bytes_sent": sent.bytes_sent,
                    "seconds": round(sent.seconds, 3),
                    "manifests": sent.manifest_keys,
                },
            ),
        )
        publish_location(work.episode_id, self.label, uri)

    # --- the whole run -----------------------------------------------------------------------

    def stages(self) -> None:
        try:
            with self.timed(Stage.CONVERT):
                job = self.convert()
            with self.timed(Stage.ALIGN):
                self.align(job)
        finally:
            if self.job is not None:  # a no-op once finished; else no staging dir stays behind
                self.job.abandon()
        with self.timed(Stage.VALIDATE):
            self.validate()
        with self.timed(Stage.UPLOAD):
            self.upload()

    def run(self) -> dict[str, Any]:
        try:
            self.stages()
        except (EpisodeDataError, BlockingChecksFailed) as exc:
            self.finish_failed(str(exc), mark=isinstance(exc, EpisodeDataError))
            raise
        except StorageError as exc:
            fetching = self.raw is None  # the raw episode could not be fetched from the store
            if isinstance(exc, ChecksumMismatchError) and (
                exc.found_in == "local file" or fetching
            ):
                # A file changed on disk since it was recorded, or the stored raw episode
                # differs from its manifest: a retry would not help.
                where = "the stored raw episode" if fetching else "its files changed on disk"
                self.finish_failed(f"{exc} ({where})", mark=True)
                raise
            what = "fetching the raw episode" if fetching else "upload"
            error = f"{what} failed, will retry on a later sweep: {exc}"
            self.logger.error("%s: %s", self.label, error)
            db.release.with_options(**self.db_options)(
                self.ctx.sessions, self.work, self.worker, self.run_id, error, label=self.label
            )
            self.publish("validated", error)
            raise
        except ConcurrentUpdateError as exc:
            self.logger.warning("%s: %s; leaving it to its new holder", self.label, exc)
            if self.run_id is not None:
                db.close_run(
                    self.ctx.sessions, self.run_id, RunOutcome.ABANDONED, str(exc), label=self.label
                )
            raise
        self.publish("uploaded", f"stored at {self.summary.uri}")
        return {
            "episode": str(self.work.episode_id),
            "label": self.label,
            "outcome": "uploaded",
            "uri": self.summary.uri,
        }

    def finish_failed(self, error: str, *, mark: bool) -> None:
        self.logger.error("%s failed: %s", self.label, error)
        if mark:  # (failed blocking checks were marked by the validate stage itself)
            db.mark_failed.with_options(**self.db_options)(
                self.ctx.sessions,
                self.work,
                self.worker,
                self.run_id,
                error,
                converter_version=pipeline.CONVERTER_VERSION,
                label=self.label,
            )
        self.publish("failed", error)

    def publish(self, outcome: str, detail: str) -> None:
        self.summary.outcome, self.summary.detail = outcome, detail
        publish_summary(self.summary)
        progress().episode_finished(self.label, outcome, detail)
