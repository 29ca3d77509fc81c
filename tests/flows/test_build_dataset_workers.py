"""`build-dataset` run from its deployment spreads the episodes' exports over the workers: one
`export-episode` flow run per episode to encode, each taken by whichever process serves the
deployment (here a `serve` process beside the test's, as `raiden serve` serves them), its task
tagged `dataset-export`; the parts meet in the object store and the release is published."""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Iterator

import pytest
from prefect.client.orchestration import get_client
from prefect.client.schemas.filters import (
    DeploymentFilter,
    DeploymentFilterName,
    FlowRunFilter,
    FlowRunFilterParentFlowRunId,
)
from prefect.deployments import run_deployment
from typer.testing import CliRunner

from flows.build_dataset_export import EXPORT_TAG
from raiden_platform.cli.app import app
from raiden_platform.db import releases
from raiden_platform.db.engine import session_scope
from tests.datasets.db_rows import convert_as_uploaded
from tests.flows.conftest import REPO, Processing, task_runs_of

pytestmark = pytest.mark.slow

SERVE = """
from prefect import serve
from flows.build_dataset import build_dataset
from flows.build_dataset_export import export_episode_flow
serve(build_dataset.to_deployment(name="build-dataset"),
      export_episode_flow.to_deployment(name="export-episode"), limit=3, query_seconds=1)
"""


@pytest.fixture
def served(processing: Processing, prefect_api: str) -> Iterator[subprocess.Popen[str]]:
    worker = subprocess.Popen(
        [sys.executable, "-c", SERVE], cwd=REPO, env=processing.subprocess_env(prefect_api),
        text=True, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, start_new_session=True,
    )  # fmt: skip
    try:
        yield worker
    finally:
        worker.terminate()
        try:
            worker.wait(timeout=30)
        except subprocess.TimeoutExpired:
            worker.kill()
            worker.wait()


def _deployed(names: set[str], timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with get_client(sync_client=True) as client:
            found = client.read_deployments(
                deployment_filter=DeploymentFilter(name=DeploymentFilterName(any_=list(names)))
            )
        if {d.name for d in found} >= names:
            return
        time.sleep(1.0)
    raise AssertionError(f"deployments {names} never appeared")


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)
def test_exports_run_as_their_own_flow_runs_on_the_workers(
    processing: Processing, served: subprocess.Popen[str]
) -> None:
    convert_as_uploaded(processing.sessions, processing.data_dir, processing.episodes[:2])
    created = CliRunner().invoke(app, ["dataset", "create", "picks", "--task", "pick_cube",
                                       "--vcodec", "h264"], catch_exceptions=False)  # fmt: skip
    assert created.exit_code == 0, created.output
    _deployed({"build-dataset", "export-episode"})
    build = run_deployment("build-dataset/build-dataset", parameters={"name": "picks"},
                           timeout=600, as_subflow=False)  # fmt: skip
    assert build.state is not None and build.state.is_completed(), build.state
    with session_scope(processing.sessions) as session:
        release = releases.get_release(session, "picks", 1)
        assert release.state == "published" and release.episode_count == 2
    with get_client(sync_client=True) as client:
        children = client.read_flow_runs(
            flow_run_filter=FlowRunFilter(
                parent_flow_run_id=FlowRunFilterParentFlowRunId(any_=[build.id])
            )
        )
    exports = [c for c in children if c.name.startswith("export-")]
    assert len(exports) == 2 and all(c.state and c.state.is_completed() for c in exports)
    assert all(c.deployment_id is not None for c in exports)  # taken by a worker, not inline
    for child in exports:
        tasks = task_runs_of(child.id, {child.name})
        assert EXPORT_TAG in tasks[child.name].tags, tasks
