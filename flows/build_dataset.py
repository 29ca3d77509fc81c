"""`build-dataset`: plan the release in SQL, export each episode (a task per episode, tagged
`dataset-export` for concurrency limits, on the pool's workers when deployed: see
`build_dataset_export`), write the release from the parts, verify it,
upload it with its manifest last, check every stored object, and only then mark it
published. A release is visible complete or not at all; a build that crashed is taken up
again by the next one (same version), reusing every part already exported.

An unchanged selection over unchanged conversions has a published release already: the run
does nothing. A new episode makes a new version that encodes only that episode.
"""

from __future__ import annotations

import json
import re
import shutil
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from prefect import flow, get_run_logger, task
from prefect.runtime import flow_run
from prefect.task_runners import ThreadPoolTaskRunner
from sqlalchemy.orm import Session, sessionmaker

from flows import dataset_store as keys
from flows.artifacts import _create as _artifact  # the house's client-closing writer
from flows.build_dataset_export import (
    BUILD_DIR,
    export_on_workers,
    export_task,
    part_dir,
    processed_dir,
    spread_over_workers,
)
from flows.context import FlowContext, flow_context
from raiden_platform.datasets import writer_version
from raiden_platform.datasets.lerobot_release import ReleaseInfo, WrittenRelease, write_release
from raiden_platform.datasets.options import ExportOptions, parse_options
from raiden_platform.datasets.parts import EpisodePart, load_part, manifest_sha256
from raiden_platform.datasets.processed import load_processed
from raiden_platform.datasets.release_verify import verify_built_release
from raiden_platform.datasets.verify import Report
from raiden_platform.datasets.webdataset import ShardSet, verify_shards, write_shards
from raiden_platform.db import release_trust, releases
from raiden_platform.db.datasets import get_dataset
from raiden_platform.db.engine import session_scope
from raiden_platform.errors import DatasetError
from raiden_platform.settings import load_settings


def artifact_key(*parts: str) -> str:
    return re.sub(r"[^a-z0-9-]+", "-", "-".join(parts).lower()).strip("-")


def options_of(sessions: sessionmaker[Session], name: str, fmt: str | None = None) -> ExportOptions:
    with session_scope(sessions) as session:
        values = dict(get_dataset(session, name).export_options)
    return parse_options({**values, "format": fmt} if fmt else values)


@task(name="plan-release", task_run_name="plan-{name}", persist_result=False)
def plan(
    sessions: sessionmaker[Session], name: str, options: ExportOptions
) -> releases.ReleasePlan:
    with session_scope(sessions) as session:
        return releases.plan_release(
            session, name, options.format, options.parameters(), writer_version(options.format)
        )


def _part(ctx: FlowContext, export_key: str, episode: str) -> EpisodePart:
    """The part of `export_key` (of `episode`, for the error), fetched when this run lacks
    it; a stored part that is not that export's is an error, never joined."""
    part = load_part(part_dir(ctx, export_key))
    if part is None or part.export_key != export_key:
        keys.fetch(
            ctx.store,
            keys.part_prefix(ctx.settings.s3_prefix, export_key),
            part_dir(ctx, export_key),
        )
        part = load_part(part_dir(ctx, export_key))
    if part is None or part.export_key != export_key:
        found = "no part.json" if part is None else f"export key {part.export_key[:12]}"
        raise DatasetError(
            f"episode {episode}: the stored part of export {export_key[:12]} has {found}; "
            "delete it from the store and build again"
        )
    return part


#: Parts fetched at once by the aggregating run (one object store request each at a time is
#: latency-bound when the exports ran on other machines).
FETCH_THREADS = 4


def _parts(ctx: FlowContext, export_keys: list[str], episodes: list[str]) -> list[EpisodePart]:
    """Every part of the release, in order, fetched from the store where this run lacks it.
    The first fetch that fails cancels those not started and is raised at once."""
    with ThreadPoolExecutor(FETCH_THREADS, thread_name_prefix="fetch-part") as pool:
        futures = [
            pool.submit(_part, ctx, k, e) for k, e in zip(export_keys, episodes, strict=True)
        ]
        try:
            for future in as_completed(futures):
                future.result()
        except BaseException:
            pool.shutdown(wait=True, cancel_futures=True)
            raise
        return [f.result() for f in futures]


@dataclass(frozen=True)
class ReleaseJob:
    """What the write and verify tasks of one release share."""

    ctx: FlowContext
    built: releases.ReleasePlan
    options: ExportOptions
    target: Path  # the local directory the release is written to
    name: str

    @property
    def ref(self) -> str:
        return f"{self.name}@{self.built.version}"


def _verifier_table(job: ReleaseJob, rows: list[dict[str, Any]], notes: list[str]) -> None:
    """The checks as a table; the notes (what they relied on) in its description."""
    key = artifact_key("dataset-verify", job.name, f"v{job.built.version}")
    said = "".join(f"; {n}" for n in notes)
    _artifact("table", key, json.dumps(rows), f"verifier of {job.ref}{said}")


@task(name="write-release", task_run_name="write-{job.name}-v{job.built.version}",
      persist_result=False)  # fmt: skip
def aggregate(job: ReleaseJob, parts: list[EpisodePart]) -> WrittenRelease:
    built, options = job.built, job.options
    info = ReleaseInfo(
        job.name,
        built.version,
        built.content_key,
        options.robot_type,
        options.chunks_size,
        options.data_files_size_in_mb,
        options.video_files_size_in_mb,
        [str(e.episode_id) for e in built.episodes],
    )
    return write_release(parts, job.target, info)


@task(name="verify-release", task_run_name="verify-{job.name}-v{job.built.version}",
      persist_result=False)  # fmt: skip
def verify(job: ReleaseJob, parts: list[EpisodePart], part_manifests: list[str]) -> Report:
    ctx, built = job.ctx, job.built
    sources = {str(e.episode_id): e for e in built.episodes}
    with session_scope(ctx.sessions) as session:
        untrusted = release_trust.positions_to_check(session, built.export_keys, part_manifests)
    report = verify_built_release(
        job.target, parts, built.export_keys, untrusted, lambda i: processed_dir(ctx, sources[i])
    )
    for note in report.notes:
        get_run_logger().info("%s: %s", job.ref, note)
    _verifier_table(
        job,
        [{"check": c.name, "passed": c.passed, "detail": c.detail} for c in report.checks],
        report.notes,
    )
    return report


@task(name="upload-release", task_run_name="upload-{name}-v{version}", persist_result=False)
def upload(ctx: FlowContext, target: Path, *, name: str, version: int) -> str:
    prefix = keys.release_prefix(ctx.settings.s3_prefix, name, version)
    keys.upload(ctx.store, target, prefix)
    problems = keys.stored_completely(ctx.store, target, prefix)
    if problems:
        raise DatasetError(f"{name}@{version}: stored copy incomplete: {problems[0]}")
    return ctx.store.uri(prefix)


@task(name="write-shards", task_run_name="shards-{job.name}-v{job.built.version}",
      persist_result=False)  # fmt: skip
def shards(job: ReleaseJob) -> ShardSet:
    built = job.built
    episodes = [load_processed(processed_dir(job.ctx, e)) for e in built.episodes]
    written = write_shards(
        episodes,
        job.target,
        job.options,
        {"dataset": job.name, "version": built.version, "content_key": built.content_key},
        [e.keep_ranges for e in built.episodes],
    )
    problems = verify_shards(job.target)
    detail = "; ".join(problems[:3]) or f"{written.samples} samples"
    _verifier_table(job, [{"check": "shards", "passed": not problems, "detail": detail}], [])
    if problems:
        raise DatasetError(f"{job.ref} failed verification: {problems[0]}")
    return written


def _publish(ctx: FlowContext, built: releases.ReleasePlan, target: Path, uri: str,
             rows: list[releases.EpisodeRows], size_bytes: int, max_error: int | None,
             filled: int | None, frames: int | None = None) -> None:  # fmt: skip
    with session_scope(ctx.sessions) as session:
        releases.publish_release(session, built.release_id, uri=uri,
                                 manifest_sha256=manifest_sha256(target), rows=rows,
                                 size_bytes=size_bytes, max_time_error_ns=max_error,
                                 filled_rows=filled, frame_count=frames,
                                 flow_run_id=str(flow_run.id) if flow_run.id else None)  # fmt: skip


def _build_shards(job: ReleaseJob) -> dict[str, Any]:
    ctx, built, target = job.ctx, job.built, job.target
    written = shards(job)
    uri = upload(ctx, target, name=job.name, version=built.version)
    _publish(ctx, built, target, uri, [], written.size_bytes, None, None, written.samples)
    return {
        "outcome": "published",
        "release": job.ref,
        "uri": uri,
        "encoded": len(built.episodes),
        "episodes": len(built.episodes),
        "frames": written.samples,
    }


def _episode_table(
    built: releases.ReleasePlan, written: WrittenRelease, parts: list[EpisodePart]
) -> list[dict[str, Any]]:
    return [
        {
            "episode": e.label,
            "uuid": str(e.episode_id),
            "rows": f"{a}-{b}",
            "frames": p.length,
            "filled": p.meta["filled_rows"],
            "max_time_error_ms": round(p.meta["max_time_error_ns"] / 1e6, 3),
            "bytes": sum(f.stat().st_size for f in p.path.rglob("*") if f.is_file()),
        }
        for e, (a, b), p in zip(built.episodes, written.rows, parts, strict=True)
    ]


@flow(
    name="build-dataset",
    flow_run_name="build-{name}",
    persist_result=False,
    task_runner=ThreadPoolTaskRunner(max_workers=2),
)
def build_dataset(name: str, fmt: str | None = None) -> dict[str, Any]:
    """Build the next release of dataset `name` (a no-op when it is up to date); `fmt`
    (lerobot, webdataset) overrides the dataset's format."""
    logger = get_run_logger()
    settings = load_settings()
    with flow_context(settings) as ctx:
        options = options_of(ctx.sessions, name, fmt)
        built = plan(ctx.sessions, name, options)
        ref = f"{name}@{built.version}"
        if built.up_to_date:
            logger.info("%s is up to date (content key %s)", ref, built.content_key[:12])
            return {"outcome": "up-to-date", "release": ref, "uri": built.uri}
        logger.info(
            "building %s: %d episodes%s",
            ref,
            len(built.episodes),
            " (resuming)" if built.resumed else "",
        )
        target = ctx.data_dir / BUILD_DIR / name / f"v{built.version}"
        try:
            job = ReleaseJob(ctx, built, options, target, name)
            if options.format == "webdataset":
                return _build_shards(job)
            if spread_over_workers():
                exported = export_on_workers(ctx, built.episodes, built.export_keys, options)
            else:
                futures = [
                    export_task.submit(ctx, e, k, options, label=e.label)
                    for e, k in zip(built.episodes, built.export_keys, strict=True)
                ]
                exported = [f.result() for f in futures]
            parts = _parts(ctx, built.export_keys, [e.label for e in built.episodes])
            part_manifests = [manifest_sha256(p.path) for p in parts]
            written = aggregate(job, parts)
            report = verify(job, parts, part_manifests)
            if not report.passed:
                raise DatasetError(f"{ref} failed verification: {report.first_failure()}")
            uri = upload(ctx, target, name=name, version=built.version)
            rows = [
                releases.EpisodeRows(i, a, b, int(p.meta["source_frames"]), digest)
                for i, ((a, b), p, digest) in enumerate(
                    zip(written.rows, parts, part_manifests, strict=True)
                )
            ]
            _publish(ctx, built, target, uri, rows, written.size_bytes,
                     written.max_time_error_ns, written.filled_rows)  # fmt: skip
        except BaseException as exc:
            shutil.rmtree(target, ignore_errors=True)
            try:
                with session_scope(ctx.sessions) as session:
                    releases.fail_release(session, built.release_id, str(exc) or repr(exc))
            except Exception as inner:  # the original error is the one to report
                logger.warning("%s: could not mark the release failed: %s", ref, inner)
            raise
        _artifact(
            "table",
            artifact_key("dataset", name, f"v{built.version}"),
            json.dumps(_episode_table(built, written, parts)),
            f"episodes of {ref}",
        )
        encoded = sum(bool(e["encoded"]) for e in exported)
        logger.info(
            "published %s at %s (%d episodes encoded, %d reused)",
            ref,
            uri,
            encoded,
            len(exported) - encoded,
        )
        return {
            "outcome": "published",
            "release": ref,
            "uri": uri,
            "encoded": encoded,
            "episodes": len(exported),
            "frames": written.frames,
        }
