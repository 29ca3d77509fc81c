"""The per-episode half of `build-dataset`: the `export-episode` task (tagged `dataset-export`,
so `prefect concurrency-limit create dataset-export N` bounds the exports across every run and
worker), and where it runs.

- Run from a deployment (`raiden serve`, `raiden serve --pool`) with the `export-episode`
  flow deployed too, the build starts one `export-episode` flow run per episode that has no
  stored part yet, and whichever worker of the pool takes a run encodes that episode there
  (fetching the processed files from the store when it lacks them) and stores the part. The
  build waits for them all; parts meet in the object store, so no disk is shared.
- Run in-process (`raiden dataset build`, tests, a run not from a deployment), the tasks run
  in the build's own process, two at a time.
"""

from __future__ import annotations

import time
import uuid
from datetime import datetime
from pathlib import Path
from typing import Any

from prefect import flow, get_run_logger, task
from prefect.client.orchestration import get_client
from prefect.deployments import run_deployment
from prefect.exceptions import ObjectNotFound
from prefect.runtime import deployment

from flows import dataset_store as keys
from flows.context import FlowContext, flow_context
from flows.progress import progress
from raiden_platform.datasets.lerobot_episode import export_episode
from raiden_platform.datasets.options import ExportOptions, parse_options
from raiden_platform.datasets.parts import load_part
from raiden_platform.datasets.processed import load_processed
from raiden_platform.db.datasets import SelectedEpisode
from raiden_platform.errors import DatasetError
from raiden_platform.settings import load_settings

EXPORT_TAG = "dataset-export"
BUILD_DIR = "datasets"  # under the data dir: parts/ (a cache) and the releases built here
EXPORT_DEPLOYMENT = "export-episode/export-episode"
POLL_S = 1.0


def processed_dir(ctx: FlowContext, episode: SelectedEpisode) -> Path:
    """The episode's processed files here, fetched from the store when this worker does not
    have them (no shared filesystem)."""
    local = ctx.data_dir / episode.processed_path
    if (local / "manifest.json").is_file():
        return local
    scratch = ctx.data_dir / BUILD_DIR / "processed" / str(episode.episode_id)
    if (scratch / "manifest.json").is_file():
        return scratch
    prefix = (
        f"{ctx.settings.s3_prefix.strip('/')}/{episode.rig}/{episode.task}/"
        f"{episode.episode_id}/processed".lstrip("/")
    )
    if not keys.is_stored(ctx.store, prefix):
        raise DatasetError(
            f"{episode.label}: its processed files are neither at {local} nor "
            f"in the store under {prefix}; reprocess it"
        )
    return keys.fetch(ctx.store, prefix, scratch)


def part_dir(ctx: FlowContext, export_key: str) -> Path:
    return ctx.data_dir / BUILD_DIR / "parts" / export_key


@task(
    name="export-episode", task_run_name="export-{label}", tags=[EXPORT_TAG], persist_result=False
)
def export_task(
    ctx: FlowContext,
    episode: SelectedEpisode,
    export_key: str,
    options: ExportOptions,
    *,
    label: str,
) -> dict[str, Any]:
    """Export one episode unless its part is stored already, checking its frames against
    the processed PNGs before the part is committed (a part that fails is not kept, and the
    run fails naming the check); the part goes to the store."""
    prefix = keys.part_prefix(ctx.settings.s3_prefix, export_key)
    target = part_dir(ctx, export_key)
    sink = progress()
    if keys.is_stored(ctx.store, prefix):
        sink.episode_finished(label, "reused", "exported before")
        return {"label": label, "encoded": False}
    part = load_part(target)
    encoded = part is None
    if part is None:
        source = load_processed(processed_dir(ctx, episode))
        sink.episode_started(label, {"frames": 0})
        part = export_episode(
            source,
            target,
            options,
            export_key,
            keep_ranges=episode.keep_ranges,
            progress=lambda done, total: sink.bytes_sent(label, done, total),
            verify=True,  # its frames against its PNGs here, so the check spreads with it
        )
    keys.upload(ctx.store, part.path, prefix)
    sink.episode_finished(label, "encoded" if encoded else "uploaded", "")
    return {"label": label, "encoded": encoded}


def episode_to_json(episode: SelectedEpisode) -> dict[str, Any]:
    return {
        "episode_id": str(episode.episode_id),
        "task": episode.task,
        "instruction": episode.instruction,
        "index": episode.index,
        "rig": episode.rig,
        "processed_path": episode.processed_path,
        "conversion_key": episode.conversion_key,
        "started_at": episode.started_at.isoformat() if episode.started_at else None,
        "keep_ranges": [list(r) for r in episode.keep_ranges] if episode.keep_ranges else None,
    }


def episode_from_json(data: dict[str, Any]) -> SelectedEpisode:
    keep = data.get("keep_ranges")
    started = data.get("started_at")
    return SelectedEpisode(
        uuid.UUID(data["episode_id"]),
        str(data["task"]),
        str(data["instruction"]),
        int(data["index"]),
        str(data["rig"]),
        str(data["processed_path"]),
        str(data["conversion_key"]),
        datetime.fromisoformat(started) if started else None,
        tuple((int(a), int(b)) for a, b in keep) if keep else None,
    )


@flow(name="export-episode", flow_run_name="export-{label}", persist_result=False)
def export_episode_flow(
    episode: dict[str, Any], export_key: str, options: dict[str, Any], label: str
) -> dict[str, Any]:
    """One episode's export on whichever worker runs this (started by `build-dataset`)."""
    with flow_context(load_settings()) as ctx:
        return export_task(
            ctx, episode_from_json(episode), export_key, parse_options(options), label=label
        )


def spread_over_workers() -> bool:
    """True when this build runs from a deployment and `export-episode` is deployed too."""
    if deployment.id is None:
        return False
    with get_client(sync_client=True) as client:
        try:
            client.read_deployment_by_name(EXPORT_DEPLOYMENT)
        except ObjectNotFound:
            return False
    return True


def export_on_workers(
    ctx: FlowContext,
    episodes: list[SelectedEpisode],
    export_keys: list[str],
    options: ExportOptions,
) -> list[dict[str, Any]]:
    """One `export-episode` run per episode without a stored part, on the pool's workers;
    returns when every one has finished (DatasetError naming the first that failed)."""
    logger = get_run_logger()
    stored = [keys.is_stored(ctx.store, keys.part_prefix(ctx.settings.s3_prefix, k))
              for k in export_keys]  # fmt: skip
    started = {}
    for episode, key, done in zip(episodes, export_keys, stored, strict=True):
        if done:
            continue
        run = run_deployment(
            EXPORT_DEPLOYMENT,
            parameters={"episode": episode_to_json(episode), "export_key": key,
                        "options": options.model_dump(mode="json"), "label": episode.label},
            timeout=0,
            as_subflow=True,
        )  # fmt: skip
        started[episode.label] = run.id  # type: ignore[union-attr]
    logger.info("%d export run(s) started on the pool, %d part(s) stored already",
                len(started), sum(stored))  # fmt: skip
    pending = dict(started)
    with get_client(sync_client=True) as client:
        while pending:
            for label, run_id in list(pending.items()):
                state = client.read_flow_run(run_id).state
                if state is None or not state.is_final():
                    continue
                del pending[label]
                if not state.is_completed():
                    raise DatasetError(
                        f"{label}: its export run ended {state.name}: {state.message or ''}"
                    )
            if pending:
                time.sleep(POLL_S)
    return [{"label": e.label, "encoded": not done}
            for e, done in zip(episodes, stored, strict=True)]  # fmt: skip
