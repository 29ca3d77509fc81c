"""`process-episode`: claim -> convert (a task per camera, in parallel) -> align -> validate ->
upload -> done, for one episode (the stages are in `episode_run`).

A run on an episode that is not ready (already uploaded by this converter version, held by a
live worker, not a successful recording) is a no-op. The claim is kept alive by a heartbeat,
so an episode whose worker dies is taken over by another once its claim expires. The stages
run while the run holds a slot of `raiden-episodes` (flows/limits.py): at most
`episode_concurrency` episodes are processed at once in the whole lab.
"""

from __future__ import annotations

import uuid
from typing import Any, cast

from prefect import flow, get_run_logger
from prefect.client.orchestration import get_client
from prefect.runtime import flow_run
from prefect.states import Completed

from flows import bookkeeping as db
from flows.context import flow_context, worker_name
from flows.episode_run import EpisodeRun, run_name
from flows.heartbeat import ClaimHeartbeat, heartbeat_interval
from flows.limits import episode_slot
from flows.progress import progress
from flows.raw_fetch import scratch_removed
from flows.retry import db_retry_options
from raiden_platform.conversion import pipeline
from raiden_platform.settings import load_settings


def _rename_run(flow_run_id: str | None, name: str) -> None:
    if flow_run_id is None:
        return
    with get_client(sync_client=True) as client:
        client.update_flow_run(uuid.UUID(flow_run_id), name=name)


def skipped_run_name(episode_id: uuid.UUID, label: str) -> str:
    """`skipped-<task>-<index>-<uuid8>` (like a processed run's name, said to be a no-op)."""
    return (
        f"skipped-{label.replace('/', '-')}-{str(episode_id)[:8]}"
        if label
        else (f"skipped-{episode_id}")
    )


def skipped(reason: str, result: dict[str, Any]) -> Any:
    return Completed(name="Skipped", message=f"left as it is: {reason}", data=result)


@flow(name="process-episode", flow_run_name="process-{episode_uuid}", persist_result=False)
def process_episode(
    episode_uuid: str, reconvert: bool = False, claimed_by: str | None = None
) -> dict[str, Any]:
    """Process one episode: claim it, convert, align, validate, upload, and record each stage.

    `reconvert` converts again even if the output is up to date (and takes an episode that is
    already uploaded or failed). `claimed_by` takes up a claim a sweep made for this worker.
    A run on an episode that is not ready (already done, held by another worker) is a no-op."""
    logger = get_run_logger()
    episode_id = uuid.UUID(episode_uuid.strip())
    run_id = str(flow_run.id) if flow_run.id else None
    settings = load_settings()
    worker = claimed_by or worker_name(run_id)
    with flow_context(settings) as ctx:
        outcome = db.claim.with_options(
            **db_retry_options(settings.db_retries, settings.db_retry_delay_s)
        )(
            ctx.sessions,
            episode_id,
            worker,
            adopt=claimed_by is not None,
            stale_after_s=settings.claim_ttl_s,
            converter_version=pipeline.CONVERTER_VERSION,
            force=reconvert,
            label=str(episode_id)[:8],
        )
        if outcome.work is None:
            logger.info("episode %s left as it is: %s", episode_id, outcome.reason)
            progress().episode_finished(str(episode_id)[:8], "skipped", outcome.reason)
            _rename_run(run_id, skipped_run_name(episode_id, outcome.label))
            result = {"episode": str(episode_id), "outcome": "skipped", "reason": outcome.reason}
            # Completed, but named Skipped with the reason as its message: the UI does not
            # show an episode left as it is as processed. Callers still get the dict.
            return cast(dict[str, Any], skipped(outcome.reason, result))
        work = outcome.work
        _rename_run(run_id, run_name(work))
        logger.info(
            "processing %s (%s) as %s, attempt %d", work.label, episode_id, worker, work.attempt
        )
        interval = heartbeat_interval(settings.claim_ttl_s)
        # The claim is kept alive while the run waits for one of the lab's episode slots.
        with ClaimHeartbeat(ctx.sessions, episode_id, worker, interval), \
                episode_slot(settings.episode_concurrency, work.label), \
                scratch_removed(ctx.data_dir, episode_id):  # fmt: skip
            return EpisodeRun(ctx, work, worker, run_id, reconvert=reconvert).run()
