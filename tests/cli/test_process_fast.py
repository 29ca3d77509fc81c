"""`raiden process` asks the database first: with nothing to do it starts no Prefect API (the
temporary one took ~12 s to say so) and returns at once; its exit code follows one rule, 0
when every named episode is uploaded at the end, 1 when one is left as it is."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from sqlalchemy.orm import Session, sessionmaker

from raiden_platform.conversion.pipeline import CONVERTER_VERSION
from raiden_platform.db.engine import session_scope
from raiden_platform.db.states import ProcessingState, Verdict
from tests.fixtures.rows import add_episode, seed_catalog

REPO = Path(__file__).resolve().parents[2]


def _process(db_url: str, home: Path, *args: str) -> tuple[subprocess.CompletedProcess[str], float]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PREFECT_", "RAIDEN_"))}
    env.update(RAIDEN_DATABASE_URL=db_url, RAIDEN_DATA_DIR=str(home / "data"),
               PREFECT_HOME=str(home / "prefect"))  # fmt: skip
    started = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "raiden_platform.cli", "process", *args],
                          env=env, cwd=home, capture_output=True, text=True,
                          timeout=120)  # fmt: skip
    return done, time.perf_counter() - started


@pytest.fixture
def catalogue(sessions: sessionmaker[Session]) -> sessionmaker[Session]:
    with session_scope(sessions) as session:
        seed_catalog(session)
        done = add_episode(session, 0)
        done.processing_state, done.converter_version = ProcessingState.UPLOADED, CONVERTER_VERSION
        add_episode(session, 1, verdict=Verdict.PENDING)
    return sessions


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)
def test_nothing_to_do_starts_no_prefect_api(
    catalogue: sessionmaker[Session], db_url: str, tmp_path: Path
) -> None:
    pending, seconds = _process(db_url, tmp_path, "--pending")
    assert pending.returncode == 0, pending.stderr
    assert pending.stdout.strip() == "nothing to do: no episode is ready"
    uploaded, _ = _process(db_url, tmp_path, "pick_cube/0")
    assert uploaded.returncode == 0, uploaded.stderr
    assert "left as it is: it is already uploaded" in uploaded.stdout
    assert "nothing to process: 1 of 1 episode uploaded" in uploaded.stdout
    left, _ = _process(db_url, tmp_path, "pick_cube/1", "pick_cube/0")
    assert left.returncode == 1, left.stderr  # one of them is not uploaded: exit 1
    assert "left as it is: its verdict is pending, not success" in left.stdout
    assert "nothing to process: 1 of 2 episodes uploaded" in left.stdout
    for done in (pending, uploaded, left):
        assert "Prefect" not in done.stdout + done.stderr, done.stdout
    assert not (tmp_path / "prefect" / "prefect.db").exists(), "a temporary API was started"
    print(f"raiden process --pending with nothing to do: {seconds:.2f} s (whole process)")
