"""`raiden dataset` on a database alone: creating, listing, showing, comparing, and its
mistakes as one line and exit 2 (the builds run in tests/flows/test_build_dataset.py)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import pytest
from sqlalchemy.orm import Session, sessionmaker

from flows import dataset_store
from raiden_platform.datasets.lerobot_release import ReleaseInfo, write_release
from raiden_platform.datasets.parts import EpisodePart
from raiden_platform.db import releases
from raiden_platform.db.datasets import get_dataset
from raiden_platform.db.engine import session_scope
from raiden_platform.storage.s3 import S3ObjectStore
from tests.datasets.db_rows import add_uploaded
from tests.fixtures.cli import one_line_error, run
from tests.fixtures.rows import seed_catalog
from tests.fixtures.s3 import ACCESS_KEY_ID, SECRET_ACCESS_KEY

if TYPE_CHECKING:
    from mypy_boto3_s3 import S3Client


@pytest.fixture
def cli_db(
    db_url: str, sessions: sessionmaker[Session], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> sessionmaker[Session]:
    monkeypatch.setenv("RAIDEN_DATABASE_URL", db_url)
    monkeypatch.setenv("RAIDEN_DATA_DIR", str(tmp_path / "data"))
    with session_scope(sessions) as session:
        seed_catalog(session)
        for index in range(3):
            add_uploaded(session, index, f"{index:064x}")
    return sessions


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)
def test_create_list_show_diff(cli_db: sessionmaker[Session]) -> None:
    made = run("dataset", "create", "picks", "-t", "pick_cube", "--exclude", "pick_cube/2",
               "--description", "first picks")  # fmt: skip
    assert made.exit_code == 0 and "2 uploaded episode(s) match now" in made.stdout, made.output
    with session_scope(cli_db) as session:
        plan = releases.plan_release(session, "picks", "lerobot", {}, "1")
        rows = [releases.EpisodeRows(0, 0, 30, 30), releases.EpisodeRows(1, 30, 61, 31)]
        releases.publish_release(session, plan.release_id, uri="file:///r/1",
                                 manifest_sha256="0" * 64, rows=rows, size_bytes=10,
                                 max_time_error_ns=20_000, filled_rows=1)  # fmt: skip
        second = releases.plan_release(session, "picks", "lerobot", {"crf": 20}, "1")
        releases.fail_release(session, second.release_id, "disk full")
    listed = run("dataset", "list")
    assert listed.exit_code == 0 and "picks" in listed.stdout and "failed" in listed.stdout
    shown = run("dataset", "show", "picks")
    assert "v1" in shown.stdout and "published" in shown.stdout and "disk full" in shown.stdout
    one = run("dataset", "show", "picks@1")
    assert "61 frames" in one.stdout and "0.020 ms" in one.stdout and "30-61" in one.stdout
    same = run("dataset", "diff", "picks@1", "picks@2")
    assert same.exit_code == 0 and "the same episodes and conversions" in same.stdout
    assert '"version": 1' in run("dataset", "show", "picks", "--json").stdout


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)
def test_mistakes_are_one_line(cli_db: sessionmaker[Session], tmp_path: Path) -> None:
    one_line_error(run("dataset", "show", "nope"), "unknown dataset 'nope'")
    one_line_error(run("dataset", "create", "x", "-t", "nope"), "unknown task 'nope'")
    one_line_error(run("dataset", "create", "bad name", "-t", "pick_cube"), "invalid dataset")
    one_line_error(run("dataset", "create", "x", "-t", "pick_cube", "--since", "soon"),
                    "--since 'soon'")  # fmt: skip
    one_line_error(run("dataset", "create", "x", "-t", "pick_cube", "--depth-max", "scene"),
                    "CAMERA=METRES")  # fmt: skip
    # The shard flags: one line naming the flag, the value and what is accepted, and no
    # dataset made (an empty --resize is an error, not resize off).
    for flag, value, expected in [
        ("--resize", "big", "--resize 'big': use HxW, two whole numbers (e.g. 224x224)"),
        ("--resize", "", "--resize '': use HxW, two whole numbers (e.g. 224x224)"),
        ("--resize", "0x10", "--resize 0x10: height and width must be at least 1 (e.g. 224x224)"),
        ("--stats-stride", "0", "--stats-stride 0: must be at least 1 (1: every sample feeds"),
        ("--still-threshold", "-1", "--still-threshold -1: must be more than 0 metres"),
        ("--still-threshold", "0", "--still-threshold 0: must be more than 0 metres"),
    ]:
        line = one_line_error(run("dataset", "create", "x", "-t", "pick_cube", "--format",
                                  "webdataset", flag, value), expected)  # fmt: skip
        assert "validation error" not in line and "pydantic" not in line, line
        one_line_error(run("dataset", "show", "x"), "unknown dataset 'x'")
    assert run("dataset", "create", "x", "-t", "pick_cube").exit_code == 0
    one_line_error(run("dataset", "create", "x", "-t", "pick_cube"), "already exists")
    # Upstream's shardify options are stored with the dataset.
    made = run("dataset", "create", "s", "-t", "pick_cube", "--format", "webdataset",
               "--resize", "48x64", "--depth-png", "--stats-stride", "10",
               "--still-threshold", "0.05")  # fmt: skip
    assert made.exit_code == 0, made.output
    with session_scope(cli_db) as session:
        stored = get_dataset(session, "s").export_options
    assert (stored["resize"], stored["depth_png"], stored["stats_stride"]) == ([48, 64], True, 10)
    assert stored["still_threshold_m"] == 0.05
    one_line_error(run("dataset", "diff", "x@1", "y@2"), "two releases of one dataset")
    one_line_error(run("dataset", "show", "x@3"), "unknown release 'x@3'")
    # The rows are there, the processed files are not: one line, nothing published.
    one_line_error(run("dataset", "build", "x", "--local", str(tmp_path / "out")),
                    "not a complete processed episode")  # fmt: skip
    one_line_error(run("dataset", "verify", str(tmp_path / "nowhere")), "no such directory")
    one_line_error(run("dataset", "verify", str(tmp_path)), "not a LeRobot dataset")
    with session_scope(cli_db) as session:
        assert releases.get_release(session, "x", 1).state == "failed"
    assert not (tmp_path / "out" / "x" / "v1").exists()


def test_verify_a_release_in_s3(
    h264_parts: list[EpisodePart],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    s3_client: S3Client,
    s3_endpoint: str,
    bucket: str,
) -> None:
    release = tmp_path / "release"
    write_release(h264_parts[:1], release, ReleaseInfo("picks", 1, "c" * 64, "bimanual_yam"))
    prefix = dataset_store.release_prefix("raiden", "picks", 1)
    dataset_store.upload(S3ObjectStore(s3_client, bucket), release, prefix)
    monkeypatch.setenv("RAIDEN_S3_ENDPOINT_URL", s3_endpoint)
    monkeypatch.setenv("AWS_ACCESS_KEY_ID", ACCESS_KEY_ID)
    monkeypatch.setenv("AWS_SECRET_ACCESS_KEY", SECRET_ACCESS_KEY)
    monkeypatch.setenv("AWS_DEFAULT_REGION", "us-east-1")
    monkeypatch.setenv("RAIDEN_DATA_DIR", str(tmp_path / "data"))
    checked = run("dataset", "verify", f"s3://{bucket}/{prefix}")
    assert checked.exit_code == 0, checked.output
    assert "video_frames" in checked.stdout and "passes" in checked.stdout
    s3_client.delete_object(Bucket=bucket, Key=f"{prefix}/data/chunk-000/file-000.parquet")
    fails = run("dataset", "verify", f"s3://{bucket}/{prefix}")
    assert fails.exit_code != 0 and "Traceback" not in fails.output
