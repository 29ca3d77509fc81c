"""Cross-cutting fixtures. Database fixtures live in tests/fixtures/database.py."""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator
from pathlib import Path

import pytest

if "PYTEST_XDIST_WORKER" in os.environ:
    # xdist workers are given COLUMNS=80 and LINES=24; the CLI's tests expect what a pipe gets
    # (a command's output read by a program), as a test run in one process sees it.
    os.environ.pop("COLUMNS", None)
    os.environ.pop("LINES", None)
if "PYTEST_XDIST_WORKER" in os.environ and "PREFECT_HOME" not in os.environ:
    # Each xdist worker gets its own Prefect home: the temporary Prefect APIs that the CLI
    # starts keep a SQLite database there, and two workers migrating one file at once collide.
    import tempfile

    os.environ["PREFECT_HOME"] = tempfile.mkdtemp(
        prefix=f"prefect-{os.environ['PYTEST_XDIST_WORKER']}-"
    )

pytest_plugins = [
    "tests.fixtures.database",
    "tests.fixtures.s3",
    "tests.fixtures.processing_episodes",
]


@pytest.fixture(autouse=True)
def clean_environ(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Iterator[None]:
    """No RAIDEN_* or AWS_* leaks in from the developer's shell, and the cwd is a temp dir so
    default paths (./data, ./raiden.toml) never touch the repository."""
    for name in list(os.environ):
        if name.startswith(("RAIDEN_", "AWS_")):
            monkeypatch.delenv(name)
    workdir = tmp_path / "cwd"
    workdir.mkdir()
    monkeypatch.chdir(workdir)
    yield


@pytest.fixture(autouse=True)
def restore_package_logger() -> Iterator[None]:
    """The CLI, run in-process by CliRunner, gives the package logger a console handler and stops
    propagation; without this, that handler outlives the test and later tests' stderr and caplog
    see (or miss) records depending on which test ran first."""
    package_logger = logging.getLogger("raiden_platform")
    saved = (package_logger.handlers[:], package_logger.level, package_logger.propagate)
    yield
    package_logger.handlers[:], package_logger.level, package_logger.propagate = (
        saved[0],
        saved[1],
        saved[2],
    )


#: Tests paced by the wall clock (the simulated rig's motors and cameras, in real time): marked
#: `realtime`, and ./dev test runs them alone before the rest runs on two workers, since a
#: starved recorder drops frames that these tests count. The lab test (tests/flows/
#: test_work_pool.py) records too, but counts no frames (its stall checks only warn), so it
#: runs with the rest.
REALTIME_TESTS = (
    "tests/recording/", "tests/devices/", "tests/cli/test_record", "tests/test_rig_devices.py",
    "tests/cli/test_first_hour_recording.py", "tests/conversion/test_extrinsics_truth.py",
)  # fmt: skip
ROOT = Path(__file__).resolve().parents[1]


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if item.path.relative_to(ROOT).as_posix().startswith(REALTIME_TESTS):
            item.add_marker(pytest.mark.realtime)


@pytest.fixture(autouse=True)
def restore_console_width() -> Iterator[None]:
    """Tests that set the console's width (monkeypatch restores it as the width it computed
    then, e.g. under a test's COLUMNS=80) must not leave it fixed for the tests after them."""
    from raiden_platform.cli import output

    saved = output.stdout._width
    yield
    output.stdout._width = saved
