from __future__ import annotations

import os
import time
import uuid
from pathlib import Path

import pytest
from sqlalchemy.orm import Session, sessionmaker

from raiden_platform.db.engine import session_scope
from raiden_platform.db.models import Episode, EpisodeFile
from raiden_platform.recording import after_commit
from raiden_platform.recording.after_commit import (
    CommittedEpisode,
    RawUploader,
    RecordedEvents,
    not_uploaded,
)
from raiden_platform.recording.controls import ScriptedControls
from raiden_platform.recording.session import RecordingSession
from raiden_platform.rig_devices import open_rig
from raiden_platform.storage import LocalObjectStore
from tests.fixtures.rows import seed_catalog
from tests.fixtures.sim_rig_config import small_sim_rig


def test_each_committed_episode_is_uploaded_with_the_manifest_last_then_announced(
    sessions: sessionmaker[Session], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    with session_scope(sessions) as db:
        seed_catalog(db)
    store = LocalObjectStore(tmp_path / "store")
    order: list[str] = []
    original = store.put_file

    def recording_put(local_path, key, **kwargs):  # type: ignore[no-untyped-def]
        order.append(key)
        return original(local_path, key, **kwargs)

    monkeypatch.setattr(store, "put_file", recording_put)
    announced: list[tuple[uuid.UUID, bool]] = []  # (episode, its manifest was stored by then)

    def announce(item: CommittedEpisode) -> None:
        key = f"lab/sim-test/pick_cube/{item.episode_id}/raw/manifest.json"
        announced.append((item.episode_id, store.exists(key)))

    uploader = RawUploader(store, "lab", sessions, then=announce)
    with open_rig(small_sim_rig()) as devices:
        session = RecordingSession(devices, tmp_path / "data", sessions, task="pick_cube",
                                   instruction="", teacher="ada")  # fmt: skip
        session.after_commit.append(uploader.submit)
        outcomes = session.run(ScriptedControls(2, 0.4))
    assert uploader.close(60)
    assert set(uploader.uploaded) == {o.episode_id for o in outcomes}
    assert announced == [(o.episode_id, True) for o in outcomes]  # after the upload, in order
    manifests = [i for i, key in enumerate(order) if key.endswith("/manifest.json")]
    assert len(manifests) == 2 and manifests[-1] == len(order) - 1
    first = outcomes[0]
    prefix = f"lab/sim-test/pick_cube/{first.episode_id}"
    assert store.exists(f"{prefix}/raw/robot_data.npz") and store.exists(
        f"{prefix}/raw/manifest.json"
    )
    with session_scope(sessions) as db:
        row = db.get(Episode, first.episode_id)
        assert row is not None and row.s3_uri == store.uri(prefix)  # the episode's location
        files = db.query(EpisodeFile).filter_by(episode_id=first.episode_id).all()
        assert files and all(f.s3_key and f.uploaded_at for f in files)
    assert not_uploaded(sessions, tmp_path / "data") == []


def test_a_failed_upload_is_announced_and_caught_up_later(
    sessions: sessionmaker[Session], tmp_path: Path
) -> None:
    """The event still goes (a worker sharing the disk can process it; others give it back),
    and the next `raiden record` on this data dir finds the episode to upload."""
    with session_scope(sessions) as db:
        seed_catalog(db)
    broken = LocalObjectStore(tmp_path / "store")
    (tmp_path / "store").write_text("not a directory")  # every put fails
    announced: list[uuid.UUID] = []
    uploader = RawUploader(broken, "lab", sessions, then=lambda item: announced.append(
        item.episode_id))  # fmt: skip
    with open_rig(small_sim_rig()) as devices:
        session = RecordingSession(devices, tmp_path / "data", sessions, task="pick_cube",
                                   instruction="", teacher="ada")  # fmt: skip
        session.after_commit.append(uploader.submit)
        (outcome,) = session.run(ScriptedControls(1, 0.4))
    assert uploader.close(60)
    assert announced == [outcome.episode_id] and uploader.uploaded == []
    (left,) = not_uploaded(sessions, tmp_path / "data")
    assert (left.episode_id, left.task, left.index, left.directory) == (
        outcome.episode_id, "pick_cube", outcome.index, outcome.directory
    )  # fmt: skip
    again = RawUploader(LocalObjectStore(tmp_path / "store2"), "lab", sessions)
    again.submit(left)
    assert again.close(60) and again.uploaded == [outcome.episode_id]
    assert not_uploaded(sessions, tmp_path / "data") == []


def test_no_prefect_api_means_no_event_and_no_wait(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """The real decision (`prefect_api_configured`), with neither the variable nor a profile
    setting: no event is sent, so Prefect never starts a throwaway server (which would block
    the recorder's exit for ~20 s and leave a database in PREFECT_HOME)."""
    from prefect.settings import PREFECT_API_URL, temporary_settings

    monkeypatch.delenv("PREFECT_API_URL", raising=False)
    monkeypatch.setenv("PREFECT_HOME", str(tmp_path / "prefect-home"))
    with temporary_settings(restore_defaults={PREFECT_API_URL}):
        assert not after_commit.prefect_api_configured()
        events = RecordedEvents()
        assert not events.enabled
        began = time.monotonic()
        events.submit(_committed(tmp_path))
        events.close()
        assert time.monotonic() - began < 1.0
    assert not (tmp_path / "prefect-home").exists()


def test_a_prefect_api_in_the_settings_counts_as_configured(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Set in a profile (Prefect's settings), not only in the environment."""
    from prefect.settings import PREFECT_API_URL, temporary_settings

    monkeypatch.delenv("PREFECT_API_URL", raising=False)
    with temporary_settings(updates={PREFECT_API_URL: "http://127.0.0.1:9/api"}):
        assert after_commit.prefect_api_configured()
    monkeypatch.setenv("PREFECT_API_URL", "http://127.0.0.1:9/api")
    assert after_commit.prefect_api_configured()


def _committed(directory: Path) -> CommittedEpisode:
    return CommittedEpisode(uuid.uuid4(), "pick_cube", 0, "sim", directory)


def test_an_imported_episode_is_announced_but_not_uploaded(tmp_path: Path) -> None:
    """Its files stay in upstream's source directory; a worker that cannot read it gives the
    episode back (docs/processing.md)."""
    directory = tmp_path / "raw" / "pick_cube" / "0000"
    directory.mkdir(parents=True)
    (directory / "upstream.json").write_text("{}")
    store = LocalObjectStore(tmp_path / "store")
    announced: list[CommittedEpisode] = []
    uploader = RawUploader(store, "lab", None, then=announced.append)
    item = _committed(directory)
    uploader.submit(item)
    assert uploader.close(10)
    assert announced == [item] and uploader.uploaded == [] and store.list("") == []


def test_a_dead_prefect_api_is_one_raiden_line_and_no_prefect_client(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture, tmp_path: Path
) -> None:
    """PREFECT_API_URL set, nothing there: one raiden line that the event was not sent and the
    sweep picks the episode up; Prefect's events client is never started (its websocket
    warnings and its ~9 s at exit stay away)."""
    import prefect.events

    from tests.test_prefect_api import closed_port

    def never(*args: object, **kwargs: object) -> None:
        raise AssertionError("emit_event was called")

    url = f"http://127.0.0.1:{closed_port()}/api"
    monkeypatch.setenv("PREFECT_API_URL", url)
    monkeypatch.setattr(prefect.events, "emit_event", never)
    events = RecordedEvents()
    assert events.enabled
    with caplog.at_level("WARNING"):
        events.submit(_committed(tmp_path))
        events.close()
    lines = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert len(lines) == 1, lines
    assert lines[0] == (
        f"pick_cube/0000: raiden.episode.recorded not sent (the Prefect API at {url}: "
        "connection refused); the next sweep of `raiden serve` picks the episode up"
    )


def test_the_recorder_opts_prefect_out_of_its_telemetry_notice(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Prefect's first-run notice landed in the middle of `raiden record`'s "opening rig"."""
    monkeypatch.delenv("DO_NOT_TRACK", raising=False)
    monkeypatch.delenv("PREFECT_API_URL", raising=False)
    after_commit.prefect_api_configured()
    assert os.environ["DO_NOT_TRACK"] == "1"
    monkeypatch.setenv("DO_NOT_TRACK", "0")  # someone's own choice is kept
    after_commit.prefect_api_configured()
    assert os.environ["DO_NOT_TRACK"] == "0"
