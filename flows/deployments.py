"""The deployments of the processing flows, served from one process (`raiden serve`) or
registered with a process work pool for workers on several machines (`raiden serve --pool`).
A pool's deployments name their flows by module path (`flows.process_episode.process_episode`),
so a worker runs them from the installed package: it needs `pip install raiden-platform` and
the settings, not a checkout at the same path as whoever deployed them.

- `process-episode/on-recorded`: runs on every `raiden.episode.recorded` event (the recorder
  emits it after each commit) with the episode's UUID, so an episode is processed seconds
  after it is recorded;
- `sweep/sweep`: every `sweep_interval_s`, the safety net for anything the events missed;
- `reprocess/reprocess`: on demand (UI, `prefect deployment run`), with task and since;
- `build-dataset/build-dataset`: on demand, with a dataset name (`raiden dataset build`);
- `export-episode/export-episode`: started by build-dataset, one run per episode to encode,
  so a release's episodes are exported on whichever workers take them.
"""

from __future__ import annotations

import inspect
from collections.abc import Coroutine
from datetime import timedelta
from typing import Any, TypeVar, cast

from prefect import Flow, serve
from prefect.deployments.runner import RunnerDeployment
from prefect.events import DeploymentEventTrigger, DeploymentTriggerTypes, TriggerTypes
from prefect.types.entrypoint import EntrypointType

from flows.build_dataset import build_dataset
from flows.build_dataset_export import export_episode_flow
from flows.context import worker_host
from flows.conversion_tasks import gpu_limit_name
from flows.limits import EPISODE_LIMIT, SWEEP_LIMIT, ensure_gpu_limit, ensure_limit
from flows.process_episode import process_episode
from flows.sweep import reprocess, sweep
from raiden_platform.errors import PrefectUnavailableError
from raiden_platform.recording.after_commit import RECORDED_EVENT
from raiden_platform.settings import Settings

TAGS = ["raiden"]
#: Each flow's entrypoint in a pool deployment: importable from the installed distribution.
ENTRYPOINTS = {
    "process-episode": "flows.process_episode.process_episode",
    "sweep": "flows.sweep.sweep",
    "reprocess": "flows.sweep.reprocess",
    "build-dataset": "flows.build_dataset.build_dataset",
    "export-episode": "flows.build_dataset_export.export_episode_flow",
}
FLOWS: dict[str, Flow[Any, Any]] = {"process-episode": process_episode, "sweep": sweep,
                                    "reprocess": reprocess,
                                    "build-dataset": build_dataset,
                                    "export-episode": export_episode_flow}  # fmt: skip


T = TypeVar("T")


def _synchronous(value: T | Coroutine[Any, Any, T]) -> T:
    """Prefect's sync-or-async methods, called from sync code, return the value itself."""
    assert not inspect.iscoroutine(value), "called from async code"
    return cast(T, value)


def recorded_trigger() -> DeploymentEventTrigger:
    return DeploymentEventTrigger(
        name="raiden-episode-recorded",
        description="process an episode as soon as the recorder commits it",
        expect={RECORDED_EVENT},
        match={"prefect.resource.id": "raiden.episode.*"},
        parameters={"episode_uuid": "{{ event.payload.episode_uuid }}"},
    )


def build_deployments(settings: Settings) -> list[RunnerDeployment]:
    return [_synchronous(d) for d in (
        process_episode.to_deployment(name="on-recorded", triggers=[recorded_trigger()],
                                      tags=TAGS),
        sweep.to_deployment(name="sweep", interval=timedelta(seconds=settings.sweep_interval_s),
                            parameters={"limit": settings.sweep_limit}, tags=TAGS),
        reprocess.to_deployment(name="reprocess", tags=TAGS),
        build_dataset.to_deployment(name="build-dataset", tags=TAGS),
        export_episode_flow.to_deployment(name="export-episode", tags=TAGS),
    )]  # fmt: skip


def ensure_lab_limits(settings: Settings) -> None:
    """The lab's limits (flows/limits.py), `raiden-episodes` set to `episode_concurrency`."""
    ensure_limit(EPISODE_LIMIT, settings.episode_concurrency, reset=True)
    ensure_limit(SWEEP_LIMIT, 1)


def serve_here(settings: Settings, *, poll_s: float = 2.0) -> None:
    """Serve every deployment from this process until it is stopped (Ctrl-C, SIGTERM). Runs
    start in subprocesses, at most `episode_concurrency + 1` at once (a sweep and as many
    event runs as there are episode slots); the limits in flows/limits.py bound the episodes
    processed at once and the sweeps, across every process serving or working for the lab."""
    ensure_lab_limits(settings)
    ensure_gpu_limit(gpu_limit_name(worker_host()), settings.zed_gpu_slots)
    serve(*build_deployments(settings), limit=settings.episode_concurrency + 1,
          query_seconds=poll_s)  # fmt: skip


def require_pool(pool: str) -> None:
    """One line saying how to create a missing work pool (Prefect's own error is a page)."""
    from prefect.client.orchestration import get_client
    from prefect.exceptions import ObjectNotFound

    with get_client(sync_client=True) as client:
        try:
            client.read_work_pool(pool)
        except ObjectNotFound:
            raise PrefectUnavailableError(
                f"no work pool {pool!r} at the Prefect API {client.api_url}: create it with "
                f"`prefect work-pool create --type process {pool}`, then run this again"
            ) from None


def deploy_to_pool(settings: Settings, pool: str) -> list[str]:
    """Register the deployments with the process work pool `pool`; workers started with
    `prefect worker start --pool POOL` import the flows from their installed package (no
    pull step, no source directory). Returns the deployment names."""
    require_pool(pool)
    ensure_lab_limits(settings)
    names = []
    triggers: dict[str, list[DeploymentTriggerTypes | TriggerTypes]] = {
        "process-episode": [recorded_trigger()]
    }
    schedules = {"sweep": timedelta(seconds=settings.sweep_interval_s)}
    deployment_names = {"process-episode": "on-recorded", "sweep": "sweep",
                        "reprocess": "reprocess", "build-dataset": "build-dataset",
                        "export-episode": "export-episode"}  # fmt: skip
    for flow_name, flow in FLOWS.items():
        flow.deploy(
            name=deployment_names[flow_name], work_pool_name=pool, tags=TAGS,
            triggers=triggers.get(flow_name), interval=schedules.get(flow_name),
            parameters={"limit": settings.sweep_limit} if flow_name == "sweep" else None,
            job_variables={"env": {"PREFECT_LOGGING_EXTRA_LOGGERS": "raiden_platform"}},
            entrypoint_type=EntrypointType.MODULE_PATH, build=False, push=False,
            print_next_steps=False, ignore_warnings=True,
        )  # fmt: skip
        names.append(f"{flow_name}/{deployment_names[flow_name]}")
    return names
