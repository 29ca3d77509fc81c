"""`raiden view EPISODE --save FILE.rrd`: the saved recording, read back headless with
Rerun's own reader, has the entities and row counts of the episode."""

from __future__ import annotations

import json
import shutil
import uuid
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

# Not skipped when missing: ./dev installs the viewer extra, so a missing Rerun is a broken set-up.
import rerun  # noqa: F401
from sqlalchemy import text as text_sql
from typer.testing import CliRunner

from raiden_platform.cli.app import app as cli
from raiden_platform.conversion import layout
from raiden_platform.db.engine import make_engine, make_session_factory, session_scope
from raiden_platform.db.states import ProcessingState
from tests.conversion.processed_fixture import CAMERAS, write_episode
from tests.fixtures.rows import add_episode, seed_catalog

FRAMES = 20


def _read_rows(path: Path) -> tuple[Counter[str], dict[str, set[str]]]:
    from rerun.chunk import RrdReader

    rows: Counter[str] = Counter()
    timelines: dict[str, set[str]] = {}
    for chunk in RrdReader(path).stream().to_chunks():
        entity = chunk.entity_path
        if entity.startswith("/__") or "__properties" in entity:
            continue  # the recording's own properties
        rows[entity] += chunk.num_rows
        timelines.setdefault(entity, set()).update(chunk.timeline_names)
    return rows, timelines


def _with_poses(processed: Path) -> None:
    """What the kinematics layout adds: end-effector poses and a wrist camera's extrinsics."""
    with np.load(processed / layout.LOWDIM_FILE) as lowdim:
        arrays = {key: lowdim[key] for key in lowdim.files}
    poses = np.tile(np.eye(4), (FRAMES, 1, 1))
    poses[:, 0, 3] = np.linspace(0.2, 0.4, FRAMES)
    arrays["ee_pose_left"] = poses
    arrays["ee_pose_right"] = poses
    arrays["T_left_from_right"] = np.eye(4)
    np.savez(processed / layout.LOWDIM_FILE, **arrays)
    (processed / "extrinsics").mkdir()
    np.save(processed / "extrinsics" / "left_wrist.npy", poses)
    cameras = {
        "cameras": [
            {"name": name, "K": [[5, 0, 4], [0, 5, 3], [0, 0, 1]], "width": 8, "height": 6}
            for name in CAMERAS
        ]
    }
    cameras["cameras"][0]["extrinsics"] = {"T_base_from_camera": np.eye(4).tolist()}
    (processed / layout.CAMERAS_FILE).write_text(json.dumps(cameras))


@pytest.fixture
def viewed(tmp_path: Path, sqlite_template: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    database = tmp_path / "raiden.db"
    shutil.copy(sqlite_template, database)
    data_dir = tmp_path / "data"
    paths = write_episode(data_dir)
    monkeypatch.setenv("RAIDEN_DATABASE_URL", f"sqlite:///{database}")
    monkeypatch.setenv("RAIDEN_DATA_DIR", str(data_dir))
    engine = make_engine(f"sqlite:///{database}")
    with session_scope(make_session_factory(engine)) as session:
        seed_catalog(session)
        episode = add_episode(session, 0, cameras=CAMERAS)
        episode.processing_state = ProcessingState.UPLOADED
        episode.processed_path = "processed/pick_cube/0000"
    engine.dispose()
    return paths.processed


def test_the_saved_recording_has_every_entity_and_row(viewed: Path, tmp_path: Path) -> None:
    _with_poses(viewed)
    out = tmp_path / "episode.rrd"
    result = CliRunner().invoke(cli, ["view", "pick_cube/0", "--save", str(out)])
    assert result.exit_code == 0, result.output
    assert f"saved pick_cube/0000 to {out}" in result.stdout
    rows, timelines = _read_rows(out)
    for camera in CAMERAS:
        assert rows[f"/world/cameras/{camera}/rgb"] == FRAMES
        assert rows[f"/world/cameras/{camera}/depth"] == FRAMES
        assert rows[f"/sync/{camera}"] == FRAMES
        assert timelines[f"/world/cameras/{camera}/rgb"] >= {"frame", "capture_time"}
    joints = [e for e in rows if e.startswith("/robot/joints/")]
    commanded = [e for e in rows if e.startswith("/robot/commanded/")]
    assert len(joints) == 14 and len(commanded) == 14
    assert all(rows[e] == FRAMES for e in joints + commanded)
    assert "/robot/joints/left_gripper" in joints and "/robot/joints/right_joint_6" in joints
    # Pinholes (static) on both cameras; the wrist camera moves, the scene camera is static.
    assert rows["/world/cameras/left_wrist"] == 1 + FRAMES
    assert rows["/world/cameras/scene"] == 1 + 1
    assert rows["/world/end_effectors/left"] == FRAMES and rows["/world/trajectories/right"] == 1


def _without_poses(processed: Path) -> None:
    """An episode converted before kinematics (converter < 1.3): joints, no poses."""
    with np.load(processed / layout.LOWDIM_FILE) as lowdim:
        arrays = {key: lowdim[key] for key in lowdim.files if "pose" not in key}
    np.savez(processed / layout.LOWDIM_FILE, **arrays)


def test_depth_is_logged_as_metric_depth(viewed: Path, tmp_path: Path) -> None:
    _without_poses(viewed)
    out = tmp_path / "episode.rrd"
    assert CliRunner().invoke(cli, ["view", "pick_cube/0", "--save", str(out)]).exit_code == 0
    from rerun.chunk import RrdReader

    schema_names = set()
    for chunk in RrdReader(out).stream().to_chunks():
        if chunk.entity_path.endswith("/depth"):
            batch = chunk.to_record_batch()
            schema_names.update(batch.schema.names)
            meters = [n for n in batch.schema.names if n.endswith("meter")]
            assert meters and batch.column(meters[0]).to_pylist()[0] == [1000.0]
    assert any("DepthImage" in name for name in schema_names), schema_names
    rows, _ = _read_rows(out)
    assert "/world/end_effectors/left" not in rows  # no poses in this episode: none drawn


def test_an_unprocessed_episode_says_what_to_do(viewed: Path, tmp_path: Path) -> None:
    shutil.rmtree(viewed)
    result = CliRunner().invoke(cli, ["view", "pick_cube/0", "--save", str(tmp_path / "x.rrd")])
    assert result.exit_code == 2
    assert "its files are not in the data dir" in result.stderr
    bad = CliRunner().invoke(cli, ["view", "pick_cube/0", "--save", str(tmp_path / "x.txt")])
    assert bad.exit_code == 2 and "must end in .rrd" in bad.stderr


def test_a_discarded_episode_is_not_sent_to_processing(viewed: Path, tmp_path: Path) -> None:
    """`raiden process` never takes a discarded episode: the error does not advise it."""
    import os

    engine = make_engine(os.environ["RAIDEN_DATABASE_URL"])
    with session_scope(make_session_factory(engine)) as session:
        episode_id = str(add_episode(session, 1, cameras=CAMERAS).id)  # recorded, unprocessed
    engine.dispose()
    save = ["--save", str(tmp_path / "x.rrd")]
    unprocessed = CliRunner().invoke(cli, ["view", episode_id, *save])
    assert unprocessed.exit_code == 2
    assert "run `raiden process pick_cube/0001`" in unprocessed.stderr
    assert CliRunner().invoke(cli, ["discard", episode_id, "--yes"]).exit_code == 0
    discarded = CliRunner().invoke(cli, ["view", episode_id, *save])
    assert discarded.exit_code == 2
    assert "is discarded: it has no processed files" in discarded.stderr
    assert "raiden process" not in discarded.stderr


def test_files_gone_from_the_data_dir_come_from_the_object_store(
    viewed: Path, tmp_path: Path
) -> None:
    import os

    from raiden_platform.db import files
    from raiden_platform.db.states import FileKind
    from raiden_platform.storage import LocalObjectStore, sha256_file, upload_tree
    from raiden_platform.storage.configured import LOCAL_STORE_DIR

    data_dir = Path(os.environ["RAIDEN_DATA_DIR"])
    entries = [(p.relative_to(viewed).as_posix(), sha256_file(p), p.stat().st_size)
               for p in sorted(viewed.rglob("*")) if p.is_file()]  # fmt: skip
    store = LocalObjectStore(data_dir / LOCAL_STORE_DIR)
    prefix = "raiden/sim/pick_cube/episode/processed"
    results = upload_tree(store, viewed, prefix, entries)
    engine = make_engine(os.environ["RAIDEN_DATABASE_URL"])
    with session_scope(make_session_factory(engine)) as session:
        episode_id = session.execute(text_sql("SELECT id FROM episodes")).scalar_one()
        records = [files.FileRecord(path, size, sha) for path, sha, size in entries]
        files.record_files(session, uuid.UUID(episode_id), FileKind.PROCESSED, records)
        keys = {r.key.removeprefix(prefix + "/"): r.key for r in results}
        files.record_uploads(session, uuid.UUID(episode_id), FileKind.PROCESSED, keys)
    engine.dispose()
    shutil.rmtree(viewed)
    out = tmp_path / "from-store.rrd"
    result = CliRunner().invoke(cli, ["view", "pick_cube/0", "--save", str(out)])
    assert result.exit_code == 0, result.output
    rows, _ = _read_rows(out)
    assert (
        rows["/world/cameras/scene/rgb"] == FRAMES and rows["/world/cameras/scene/depth"] == FRAMES
    )
    assert len([e for e in rows if e.startswith("/robot/joints/")]) == 14
