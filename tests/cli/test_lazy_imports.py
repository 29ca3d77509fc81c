"""The CLI loads what a command uses, nothing more: `raiden status`, `raiden label` and
`raiden --help` stay fast because Prefect, OpenCV, the camera SDKs and Alembic are never
imported for them, nor on SQLite the PostgreSQL dialect and driver; `raiden status` creates
no table, `raiden label` no mapped class and (one plain line) no Rich console."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from raiden_platform.cli.app import COMMANDS, app
from raiden_platform.db import migrate
from raiden_platform.db.engine import make_engine, make_session_factory, session_scope
from raiden_platform.db.states import Verdict
from tests.fixtures.rows import add_episode, seed_catalog

HEAVY = ("prefect", "cv2", "pyrealsense2", "alembic")
#: What a SQLite database never needs (the models name no PostgreSQL-only keyword at import).
POSTGRESQL = ("sqlalchemy.dialects.postgresql", "psycopg")
#: The models (label maps no class: it reads and writes `db.tables`; status builds not even
#: those, it reads light handles), and Rich's console (label prints one line).
WATCHED = (*HEAVY, *POSTGRESQL, "sqlalchemy", "rich.console", "rich.table",
           "raiden_platform.db.models", "raiden_platform.db.episode_models",
           "raiden_platform.db.tables")  # fmt: skip
#: Not a module: set when the ORM's mappers were configured (status reads tables, not classes).
MAPPERS = "mappers-configured"


def _loaded_after(args: list[str], cwd: Path) -> set[str]:
    """Which of WATCHED a fresh interpreter has loaded after `raiden ARGS` (which must work),
    and MAPPERS if it configured the mappers."""
    code = (
        "import sys\n"
        "from raiden_platform.cli.app import app\n"
        "try:\n"
        f"    app({args!r})\n"
        "except SystemExit as exc:\n"
        "    assert not exc.code, exc.code\n"
        "models = sys.modules.get('raiden_platform.db.episode_models')\n"
        "mapped = models is not None and any(m.configured for m in models.Base.registry.mappers)\n"
        f"print('LOADED', *(m for m in {WATCHED!r} if m in sys.modules), *[{MAPPERS!r}][:mapped])\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=cwd, timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr
    return set(done.stdout.rsplit("LOADED", 1)[1].split())


@pytest.fixture
def sqlite_cwd(sqlite_template: Path, tmp_path: Path) -> Path:
    """A directory whose ./data/raiden.db (the default database) holds episode pick_cube/0."""
    (tmp_path / "data").mkdir()
    path = tmp_path / "data" / "raiden.db"
    shutil.copy(sqlite_template, path)
    engine = make_engine(f"sqlite:///{path}")
    with session_scope(make_session_factory(engine)) as session:
        seed_catalog(session)
        add_episode(session, 0, verdict=Verdict.PENDING)
    engine.dispose()
    return tmp_path


def test_importing_the_app_loads_no_heavy_library(tmp_path: Path) -> None:
    code = f"import sys, raiden_platform.cli.app; print([m for m in {HEAVY!r} if m in sys.modules])"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=tmp_path, timeout=120, check=True)  # fmt: skip
    assert done.stdout.strip() == "[]"


def test_status_label_and_help_load_only_what_they_use(sqlite_cwd: Path) -> None:
    assert _loaded_after(["status"], sqlite_cwd) == {"sqlalchemy", "rich.console", "rich.table"}
    assert _loaded_after(["label", "pick_cube/0", "failure"], sqlite_cwd) == {
        "sqlalchemy", "raiden_platform.db.tables",
    }  # fmt: skip
    assert _loaded_after(["--help"], sqlite_cwd) == set()


@pytest.mark.parametrize("name", list(COMMANDS))
def test_every_listed_command_loads(name: str) -> None:
    result = CliRunner().invoke(app, [name, "--help"])
    assert result.exit_code == 0, result.output
    assert "<bool>" not in result.output


def test_every_option_of_the_demo_is_described() -> None:
    from raiden_platform.cli.demo_command import demo_command

    app_ = typer.Typer()
    app_.command()(demo_command)
    for param in typer.main.get_command(app_).params:
        assert getattr(param, "help", None), param.name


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
