"""The CLI loads what a command uses, nothing more: `raiden status` and `raiden --help` stay
fast because Prefect, OpenCV, the camera SDKs and Alembic are never imported for them."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from raiden_platform.cli.app import COMMANDS, app
from raiden_platform.db import migrate

HEAVY = ("prefect", "cv2", "pyrealsense2", "alembic")


def _loaded_after(args: list[str], cwd: Path) -> set[str]:
    """Which of HEAVY (and sqlalchemy) a fresh interpreter has loaded after `raiden ARGS`."""
    code = (
        "import sys\n"
        "from raiden_platform.cli.app import app\n"
        "try:\n"
        f"    app({args!r})\n"
        "except SystemExit:\n"
        "    pass\n"
        f"print('LOADED', *(m for m in {(*HEAVY, 'sqlalchemy')!r} if m in sys.modules))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=cwd, timeout=120, check=True)  # fmt: skip
    return set(done.stdout.rsplit("LOADED", 1)[1].split())


def test_importing_the_app_loads_no_heavy_library(tmp_path: Path) -> None:
    code = f"import sys, raiden_platform.cli.app; print([m for m in {HEAVY!r} if m in sys.modules])"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=tmp_path, timeout=120, check=True)  # fmt: skip
    assert done.stdout.strip() == "[]"


def test_status_and_help_load_only_what_they_use(tmp_path: Path) -> None:
    assert _loaded_after(["status"], tmp_path) == {"sqlalchemy"}
    assert _loaded_after(["--help"], tmp_path) == set()


@pytest.mark.parametrize("name", list(COMMANDS))
def test_every_listed_command_loads(name: str) -> None:
    result = CliRunner().invoke(app, [name, "--help"])
    assert result.exit_code == 0, result.output
    assert "<bool>" not in result.output


def test_the_top_level_help_lists_every_command_on_one_line_each() -> None:
    result = CliRunner().invoke(app, ["--help"], env={"COLUMNS": "120"})
    assert result.exit_code == 0
    assert "<bool>" not in result.output
    for name, (_, _, line) in COMMANDS.items():
        assert f" {name} " in result.output and line in result.output


def test_the_schema_head_is_read_without_alembic_as_alembic_reads_it() -> None:
    from alembic.script import ScriptDirectory

    assert (
        migrate.head_revision() == ScriptDirectory.from_config(migrate._config()).get_current_head()
    )
