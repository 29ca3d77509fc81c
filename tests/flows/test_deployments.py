"""Deployments a worker runs from the installed package: `raiden serve --pool` registers module
entrypoints (no pull step, no source directory), and each resolves from a wheel installed
(not editable) away from the checkout. The work-pool test runs its workers that way too."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from prefect.client.orchestration import get_client
from prefect.client.schemas.actions import WorkPoolCreate

from flows.deployments import ENTRYPOINTS, deploy_to_pool
from raiden_platform.settings import Settings

POOL = "raiden-deployments-test"

RESOLVE = """
import json, sys
from prefect.flows import load_flow_from_entrypoint
found = {}
for entrypoint in json.loads(sys.argv[1]):
    flow = load_flow_from_entrypoint(entrypoint, use_placeholder_flow=False)
    module = sys.modules[entrypoint.rsplit(".", 1)[0]]
    found[entrypoint] = [flow.name, module.__file__]
import raiden_platform.db.migrate as migrate
found["migrations"] = [str(migrate.migrations_dir())]
print(json.dumps(found))
"""


def test_pool_deployments_name_module_entrypoints(tmp_path: Path) -> None:
    with get_client(sync_client=True) as client:
        client.create_work_pool(WorkPoolCreate(name=POOL, type="process"), overwrite=True)
    names = deploy_to_pool(Settings(data_dir=tmp_path / "data"), POOL)
    assert names == [
        "process-episode/on-recorded", "sweep/sweep", "reprocess/reprocess",
        "build-dataset/build-dataset", "export-episode/export-episode",
    ]  # fmt: skip
    with get_client(sync_client=True) as client:
        for name in names:
            deployment = client.read_deployment_by_name(name)
            assert deployment.entrypoint == ENTRYPOINTS[name.split("/")[0]]
            assert not deployment.pull_steps and deployment.path in (None, ".", "")
            assert deployment.work_pool_name == POOL


def test_each_entrypoint_resolves_from_an_installed_wheel(
    installed_package: Path, tmp_path: Path
) -> None:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_")}
    env.update(PYTHONPATH=str(installed_package), PREFECT_HOME=str(tmp_path / "prefect"))
    done = subprocess.run(
        [sys.executable, "-c", RESOLVE, json.dumps(list(ENTRYPOINTS.values()))],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    found = json.loads(done.stdout.strip().splitlines()[-1])
    for flow_name, entrypoint in ENTRYPOINTS.items():
        name, module_file = found[entrypoint]
        assert name == flow_name
        assert Path(module_file).is_relative_to(installed_package), module_file
    (migrations,) = found["migrations"]
    assert Path(migrations).is_relative_to(installed_package)  # the wheel's own, bundled
    assert (Path(migrations) / "versions").is_dir()
