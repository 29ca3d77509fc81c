"""What we publish in Prefect shows up in its UI: `prefect server start` on loopback (UI
included), one fixture episode processed by `raiden process` against it, then Debian's
chromium on the flow run's page: the run shows Completed, its Artifacts tab lists the episode
summary and the checks table, and the table shows the values `validation_checks` holds.
Role- and text-based selectors, as PrefectHQ's own UI tests use (ui-v2/e2e)."""

from __future__ import annotations

import math
import os
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from sqlalchemy import select

from raiden_platform.db.engine import make_engine, make_session_factory, session_scope
from raiden_platform.db.models import ProcessingRun, ValidationCheck
from raiden_platform.web.prefect_links import flow_run_url
from tests.fixtures.episodes import RecordedEpisodes
from tests.fixtures.processing_episodes import register_copies
from tests.flows.lab import LAB_SETTINGS
from tests.web.browser import free_port, open_page

pytestmark = pytest.mark.slow

PREFECT = str(Path(sys.executable).with_name("prefect"))
#: The lab test's settings: timing-sensitive checks of the simulated rig only warn.
SETTINGS = LAB_SETTINGS


@pytest.fixture
def prefect_ui(tmp_path: Path) -> Iterator[tuple[str, dict[str, str]]]:
    """A Prefect server with its UI on a free loopback port, and the environment to reach it."""
    home = tmp_path / "prefect-home"
    home.mkdir()
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_")}
    env.update(
        PREFECT_HOME=str(home),
        PREFECT_API_URL=f"http://127.0.0.1:{port}/api",
        PREFECT_SERVER_ANALYTICS_ENABLED="false",
    )
    log = (tmp_path / "prefect-server.log").open("wb")
    server = subprocess.Popen(
        [PREFECT, "server", "start", "--host", "127.0.0.1", "--port", str(port)],
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 120
        while True:
            if server.poll() is not None:
                output = (tmp_path / "prefect-server.log").read_text()[-2000:]
                pytest.fail(f"prefect server exited: {output}")
            try:
                if httpx.get(f"http://127.0.0.1:{port}/api/health", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline:
                pytest.fail("prefect server did not answer in 120 s")
            time.sleep(0.5)
        yield f"http://127.0.0.1:{port}", env
    finally:
        server.terminate()  # one SIGTERM stops `prefect server start` (prefect-notes §6)
        try:
            server.wait(30)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait(10)
        log.close()


def _processed_episode(
    tmp_path: Path, sqlite_template: Path, recorded: RecordedEpisodes, env: dict[str, str]
) -> tuple[Any, str, dict[str, str]]:
    database = tmp_path / "raiden.db"
    shutil.copy(sqlite_template, database)
    engine = make_engine(f"sqlite:///{database}")
    sessions = make_session_factory(engine)
    data_dir = tmp_path / "data"
    episode_id = register_copies(recorded, data_dir, sessions)[0]
    (tmp_path / "raiden.toml").write_text(SETTINGS)
    run_env = {
        **env,
        "RAIDEN_DATA_DIR": str(data_dir),
        "RAIDEN_DATABASE_URL": f"sqlite:///{database}",
        "RAIDEN_CONFIG_FILE": str(tmp_path / "raiden.toml"),
        "RAIDEN_WEB_URL": "http://127.0.0.1:8765",
    }
    done = subprocess.run(
        [sys.executable, "-m", "raiden_platform.cli", "process", str(episode_id)],
        env=run_env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    return sessions, str(episode_id), run_env


def test_the_prefect_ui_shows_the_run_and_its_artifacts(
    prefect_ui: tuple[str, dict[str, str]],
    fixture_episodes: RecordedEpisodes,
    sqlite_template: Path,
    tmp_path: Path,
    browser: Any,
) -> None:
    from playwright.sync_api import expect

    url, env = prefect_ui
    sessions, episode_id, _ = _processed_episode(tmp_path, sqlite_template, fixture_episodes, env)
    with session_scope(sessions) as session:
        flow_run_id = session.scalar(
            select(ProcessingRun.flow_run_id).where(ProcessingRun.stage == "validate")
        )
        checks = {c.name: c for c in session.scalars(select(ValidationCheck))}
    sessions.kw["bind"].dispose()
    assert flow_run_id and len(checks) >= 10

    # The link the console makes (the V2 UI, Prefect 3.9's default, is under /v2).
    with open_page(browser, flow_run_url(url, flow_run_id)) as page:
        expect(page.get_by_role("main").get_by_text("Completed").first).to_be_visible()
        page.get_by_role("tab", name="Artifacts").click()
        panel = page.get_by_role("tabpanel", name="Artifacts")
        summary = panel.get_by_role("link", name=re.compile(f"MARKDOWN episode-{episode_id}"))
        checks_link = panel.get_by_role("link", name=re.compile(f"TABLE checks-{episode_id}"))
        expect(summary).to_be_visible()
        expect(checks_link).to_be_visible()
        page.screenshot(path=str(tmp_path / "prefect-flow-run.png"), full_page=True)

        checks_link.click()
        artifact = page.get_by_role("tabpanel", name="Artifact")
        table = artifact.get_by_role("table")
        expect(table.get_by_role("columnheader", name="measured")).to_be_visible()
        page.screenshot(path=str(tmp_path / "prefect-checks.png"), full_page=True)
        shown = {}
        for name in checks:  # the table shows 10 rows a page: find each with its search box
            artifact.get_by_role("textbox", name="Search").fill(name)
            expect(table.get_by_role("row", name=re.compile(f"^{name} "))).to_have_count(1)
            shown.update(_table_rows(table))

        page.go_back()
        page.get_by_role("tab", name="Artifacts").click()
        summary.click()
        review = page.get_by_role("link", name="review pick_cube/0000 in the console")
        expect(review).to_have_attribute("href", f"http://127.0.0.1:8765/episodes/{episode_id}")
    assert set(checks) <= set(shown), (sorted(shown), sorted(checks))
    for name, row in shown.items():
        stored = checks[name]
        assert row["passed"].lower() == str(stored.passed).lower(), name
        for column, value in (("measured", stored.measured_value), ("threshold", stored.threshold)):
            _assert_same_number(row[column], value, f"{name} {column}")


def _table_rows(table: Any) -> dict[str, dict[str, str]]:
    headers = [h.strip() for h in table.get_by_role("columnheader").all_inner_texts()]
    rows: dict[str, dict[str, str]] = {}
    for row in table.get_by_role("row").all()[1:]:
        cells = [c.strip() for c in row.get_by_role("cell").all_inner_texts()]
        if len(cells) == len(headers):
            values = dict(zip(headers, cells, strict=True))
            rows[values["check"]] = values
    return rows


def _assert_same_number(text_value: str, stored: float | None, what: str) -> None:
    if stored is None or (isinstance(stored, float) and not math.isfinite(stored)):
        assert text_value in ("", "null", "None", "-"), (what, text_value)
        return
    assert re.fullmatch(r"-?[\d.e+-]+", text_value), (what, text_value)
    assert math.isclose(float(text_value), stored, rel_tol=1e-9, abs_tol=1e-12), (what, text_value)
