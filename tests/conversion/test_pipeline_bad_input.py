"""Bad input: each problem is one error naming the file, and nothing partial is left."""

from __future__ import annotations

import hashlib
import json
import sqlite3
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from raiden_platform.conversion.pipeline import convert_episode
from raiden_platform.errors import EpisodeDataError
from tests.fixtures.episodes import RecordedEpisodes, record_episodes


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> RecordedEpisodes:
    return record_episodes(tmp_path_factory.mktemp("bad"), episodes=1, duration_s=1.0,
                           cameras=2, size=(160, 120))  # fmt: skip


def _remanifest(raw: Path, relative: str) -> None:
    """Make the manifest agree with a file changed after recording (a corrupt recorder)."""
    manifest = json.loads((raw / "manifest.json").read_text())
    for entry in manifest["files"]:
        if entry["path"] == relative:
            data = (raw / relative).read_bytes()
            entry["bytes"], entry["sha256"] = len(data), hashlib.sha256(data).hexdigest()
    (raw / "manifest.json").write_text(json.dumps(manifest))


def _truncate_camera(raw: Path) -> None:
    path = raw / "cameras" / "scene.db3"
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 3])


def _truncate_camera_and_manifest(raw: Path) -> None:
    _truncate_camera(raw)
    _remanifest(raw, "cameras/scene.db3")


def _zero_frames(raw: Path) -> None:
    with sqlite3.connect(raw / "cameras" / "left_wrist.db3") as db:
        db.execute("DELETE FROM messages WHERE topic_id IN (SELECT id FROM topics WHERE name "
                   "LIKE '%image/data%')")  # fmt: skip
    _remanifest(raw, "cameras/left_wrist.db3")


def _damage_colour_frame(raw: Path) -> None:
    """One bit of one stored colour PNG flipped; the manifest agrees (a corrupt recorder)."""
    path = raw / "cameras" / "scene.db3"
    with sqlite3.connect(path) as db:
        (message_id, data) = db.execute(
            "SELECT m.id, m.data FROM messages m JOIN topics t ON t.id = m.topic_id"
            " WHERE t.name LIKE '%Color_0/image/data/compressed' ORDER BY m.id LIMIT 1 OFFSET 4"
        ).fetchone()
        damaged = bytearray(data)
        damaged[len(damaged) // 2] ^= 0x01
        db.execute("UPDATE messages SET data = ? WHERE id = ?", (bytes(damaged), message_id))
    db.close()
    _remanifest(raw, "cameras/scene.db3")


def _robot_missing_key(raw: Path) -> None:
    with np.load(raw / "robot_data.npz") as data:
        arrays = {k: data[k] for k in data.files if not k.endswith("_joint_pos_7d")}
    np.savez(raw / "robot_data.npz", **arrays)


def _metadata_field_missing(raw: Path) -> None:
    metadata = json.loads((raw / "metadata.json").read_text())
    del metadata["reference_camera"]
    (raw / "metadata.json").write_text(json.dumps(metadata))


CASES: dict[str, tuple[Callable[[Path], None], str, str]] = {
    "truncated recording": (_truncate_camera, "scene.db3", "truncated"),
    "truncated recording, manifest agrees": (_truncate_camera_and_manifest, "scene.db3", ""),
    "missing camera file": (lambda r: (r / "cameras" / "scene.db3").unlink(), "scene.db3",
                            "missing"),
    "camera with zero frames": (_zero_frames, "left_wrist.db3", "frames"),
    "damaged colour frame, manifest agrees": (_damage_colour_frame, "scene.db3",
                                              "frame 4 is damaged"),
    "robot data corrupt": (lambda r: (r / "robot_data.npz").write_bytes(b"PK\x03\x04junk"),
                           "robot_data.npz", "readable"),
    "robot data missing keys": (_robot_missing_key, "robot_data.npz", "missing keys"),
    "metadata invalid JSON": (lambda r: (r / "metadata.json").write_text("{"), "metadata.json",
                              "JSON"),
    "metadata field missing": (_metadata_field_missing, "metadata.json", "reference_camera"),
    "no manifest": (lambda r: (r / "manifest.json").unlink(), "manifest.json", "never committed"),
}  # fmt: skip


@pytest.mark.parametrize("case", CASES)
def test_bad_input_fails_naming_the_file_and_leaves_nothing(
    case: str, recorded: RecordedEpisodes, tmp_path: Path
) -> None:
    damage, file_name, words = CASES[case]
    raw = recorded.copy_to(tmp_path)[0]
    damage(raw)
    out = tmp_path / "processed" / raw.parent.name / raw.name
    with pytest.raises(EpisodeDataError) as caught:
        convert_episode(raw, out)
    message = str(caught.value)
    assert file_name in message and words in message, message
    assert "\n" not in message
    processed = tmp_path / "processed" / raw.parent.name
    assert not processed.exists() or list(processed.iterdir()) == []
