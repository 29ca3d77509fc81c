"""`sweep` and `reprocess`: run `process-episode` for many episodes, a few at a time.

`sweep` is the safety net behind the event trigger: it claims the oldest ready episode
(recorded, complete, verdict success, not processed, a stale claim, a claim given back after
a failed upload, or processed by an older converter version), one at a time as a slot frees
up, so it never holds more claims than it is working on. At most one sweep runs at a time in
the lab (`raiden-sweep`, flows/limits.py); one that finds another running does nothing.
`reprocess` takes the episodes of a task (and, optionally, since a time) and converts them
again. Their episodes, like those of event runs, wait for the lab's `raiden-episodes` slots.
"""

from __future__ import annotations

import contextvars
import functools
import uuid
from collections import Counter
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from datetime import UTC, datetime
from typing import Any

from prefect import flow, get_run_logger
from prefect.runtime import flow_run

from flows import bookkeeping as db
from flows.context import flow_context, worker_name
from flows.heartbeat import ClaimHeartbeat, heartbeat_interval
from flows.limits import sole_sweep
from flows.process_episode import process_episode
from flows.retry import db_retry_options
from flows.states import state_result
from raiden_platform.conversion import pipeline
from raiden_platform.settings import load_settings

#: (episode uuid, label) of the next episode to run, or None when there is none.
NextEpisode = Callable[[], tuple[str, str] | None]


def run_episode(
    episode_uuid: str, *, reconvert: bool, claimed_by: str | None, label: str
) -> dict[str, Any]:
    """`process-episode` as a subflow; its failure is reported, not raised, so one bad
    episode does not stop the others."""
    state = process_episode(
        episode_uuid, reconvert=reconvert, claimed_by=claimed_by, return_state=True
    )
    if state.is_completed():
        result: dict[str, Any] = state_result(state)
        return result
    return {
        "episode": episode_uuid,
        "label": label,
        "outcome": "failed",
        "reason": state.message or state.name,
    }


def run_all(
    next_episode: NextEpisode, concurrency: int, *, reconvert: bool, claimed_by: str | None
) -> list[dict[str, Any]]:
    """Keep up to `concurrency` episodes running as subflows, asking for the next as each
    finishes. Each runs in a thread with a copy of this flow's context (which makes it a
    subflow of this run, and carries the caller's progress sink)."""
    results: list[dict[str, Any]] = []
    with ThreadPoolExecutor(concurrency, thread_name_prefix="episode") as pool:
        running: set[Future[dict[str, Any]]] = set()
        exhausted = False
        while True:
            while not exhausted and len(running) < concurrency:
                item = next_episode()
                if item is None:
                    exhausted = True
                    break
                episode_uuid, label = item
                call = functools.partial(
                    run_episode, episode_uuid, reconvert=reconvert, claimed_by=claimed_by,
                    label=label,
                )  # fmt: skip
                running.add(pool.submit(contextvars.copy_context().run, call))
            if not running:
                return results
            done, running = wait(running, return_when=FIRST_COMPLETED)
            results += [future.result() for future in done]


def _episodes(count: int) -> str:
    return f"{count} episode{'' if count == 1 else 's'}"


def _report(results: list[dict[str, Any]]) -> dict[str, int]:
    logger = get_run_logger()
    for result in results:
        if result["outcome"] != "uploaded":
            logger.warning(
                "%s: %s (%s)",
                result.get("label", result["episode"]),
                result["outcome"],
                result.get("reason", ""),
            )
    counts = dict(Counter(str(r["outcome"]) for r in results))
    logger.info(
        "processed %s: %s",
        _episodes(len(results)),
        ", ".join(f"{n} {outcome}" for outcome, n in sorted(counts.items())) or "none",
    )
    return counts


@flow(name="sweep", persist_result=False)
def sweep(limit: int | None = None, concurrency: int | None = None) -> dict[str, int]:
    """Process up to `limit` ready episodes (default: settings.sweep_limit), `concurrency` at
    a time (default: settings.episode_concurrency). Returns counts per outcome."""
    settings = load_settings()
    limit = limit or settings.sweep_limit
    worker = worker_name(str(flow_run.id) if flow_run.id else None)
    options = db_retry_options(settings.db_retries, settings.db_retry_delay_s)
    with sole_sweep() as alone, flow_context(settings) as ctx:
        if not alone:
            get_run_logger().warning("another sweep is running: this one does nothing")
            return {}
        taken: set[uuid.UUID] = set()

        def next_episode() -> tuple[str, str] | None:
            if len(taken) >= limit:
                return None
            picked = db.claim_next.with_options(**options)(
                ctx.sessions,
                worker,
                stale_after_s=settings.claim_ttl_s,
                converter_version=pipeline.CONVERTER_VERSION,
            )
            if picked is None:
                return None
            if picked in taken:  # our own claim went stale before its turn came: stop here
                get_run_logger().warning(
                    "episode %s waited longer than the claim TTL (%g s); raise claim_ttl_s",
                    picked, settings.claim_ttl_s,
                )  # fmt: skip
                return None
            taken.add(picked)
            label = db.episode_label.with_options(**options)(ctx.sessions, picked)
            return str(picked), label

        with ClaimHeartbeat(ctx.sessions, None, worker, heartbeat_interval(settings.claim_ttl_s)):
            results = run_all(
                next_episode,
                concurrency or settings.episode_concurrency,
                reconvert=False,
                claimed_by=worker,
            )
    return _report(results)


def as_utc(since: datetime | None) -> datetime | None:
    """A time a person gave (`-p since=2026-12-01`, `2026-12-01T08:00`) without a zone is UTC,
    as every time the platform stores; one with a zone is converted to UTC."""
    if since is None:
        return None
    return since.replace(tzinfo=UTC) if since.tzinfo is None else since.astimezone(UTC)


@flow(name="reprocess", persist_result=False)
def reprocess(
    task: str | None = None, since: datetime | None = None, concurrency: int | None = None
) -> dict[str, int]:
    """Convert, validate and upload again every successful episode of `task` (all tasks when
    not given) recorded since `since` (UTC when it has no zone: a date means its midnight
    UTC), even if it is up to date or failed before."""
    since = as_utc(since)
    settings = load_settings()
    options = db_retry_options(settings.db_retries, settings.db_retry_delay_s)
    with flow_context(settings) as ctx:
        found: list[uuid.UUID] = db.find_reprocess.with_options(**options)(
            ctx.sessions, task_name=task, since=since, stale_after_s=settings.claim_ttl_s
        )
        get_run_logger().info(
            "reprocessing %s%s%s",
            _episodes(len(found)),
            f" of task {task}" if task else "",
            f" since {since.isoformat()}" if since else "",
        )
        pending = iter(found)

        def next_episode() -> tuple[str, str] | None:
            episode_id = next(pending, None)
            if episode_id is None:
                return None
            return str(episode_id), db.episode_label.with_options(**options)(
                ctx.sessions, episode_id
            )

        results = run_all(
            next_episode,
            concurrency or settings.episode_concurrency,
            reconvert=True,
            claimed_by=None,
        )
    return _report(results)
