"""The index of a ROS1 `.bag` (`rosbag1_index`) on the bag pyrealsense2 2.56.5 recorded
(tests/fixtures/old_bag): the frames it counts, and bags whose index is lost or wrong. No SDK."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from raiden_platform.conversion.readers.realsense_reader import count_container_frames
from raiden_platform.conversion.readers.rosbag1_index import MAGIC, chunk_problems, read_bag_index
from raiden_platform.errors import EpisodeDataError
from tests.fixtures.realsense_bag import (
    COLOR_TOPIC,
    DEPTH_TOPIC,
    OLD_BAG,
    miscounted_bag,
    old_bag_sidecar,
    unindexed_bag,
)


def test_the_index_counts_the_frames_recorded() -> None:
    n = len(old_bag_sidecar()["frames"])
    assert count_container_frames(OLD_BAG) == {"color": n, "depth": n}
    index = read_bag_index(OLD_BAG)
    topics = index.topic_counts()
    assert topics[COLOR_TOPIC] == topics[DEPTH_TOPIC] == n
    # Per frame the recorder also wrote metadata messages, which are not frames.
    assert topics["/device_0/sensor_1/Color_0/image/metadata"] > n
    assert "/device_0/sensor_1/Color_0/info" in topics
    assert len(index.chunks) > 1 and index.chunks[0].chunk_pos == index.first_record_pos
    assert chunk_problems(OLD_BAG, index) == []


def _cut(size: Callable[[int], int]) -> Callable[[Path], None]:
    def cut(path: Path) -> None:
        data = OLD_BAG.read_bytes()
        path.write_bytes(data[: size(len(data))])

    return cut


def _first_chunk_only(path: Path) -> None:
    _cut(lambda _: read_bag_index(OLD_BAG).chunks[1].chunk_pos)(path)


def _unindexed(path: Path) -> None:
    unindexed_bag(path)


def _garbage(path: Path) -> None:
    path.write_bytes(MAGIC + np.random.default_rng(0).bytes(100_000))


@pytest.mark.parametrize(("damage", "expected"), [
    (_cut(lambda n: n // 2), "outside the file's"),  # the index was at the end
    (_first_chunk_only, "outside the file's"),
    (_cut(lambda n: n - 3), "past the end of the file"),  # the last chunk info cut short
    (_cut(lambda _: len(MAGIC) + 10), "past the end of the file"),  # inside the bag header
    (_cut(lambda _: 5), "too short for a bag"),
    (_cut(lambda _: 0), "too short for a bag"),
    (_unindexed, "unindexed"),
    (_garbage, "claims a"),
])  # fmt: skip
def test_a_bag_without_a_readable_index_is_a_clear_error(
    damage: Callable[[Path], None], expected: str, tmp_path: Path
) -> None:
    path = tmp_path / "broken.bag"
    damage(path)
    with pytest.raises(EpisodeDataError, match=r"broken\.bag: not a readable ROS1 bag") as error:
        count_container_frames(path)
    assert error.value.path == str(path)
    assert expected in str(error.value)


def test_not_a_bag_at_all(tmp_path: Path) -> None:
    path = tmp_path / "other.bag"
    path.write_bytes(b"SQLite format 3\x00" + bytes(4096))
    with pytest.raises(EpisodeDataError, match=r"other\.bag: .*no '#ROSBAG V2\.0' line"):
        read_bag_index(path)
    with pytest.raises(EpisodeDataError, match=r"absent\.bag: no such file"):
        read_bag_index(tmp_path / "absent.bag")


def test_an_index_that_disagrees_with_its_chunk(tmp_path: Path) -> None:
    """The bag's index (at the end) and each chunk's own index data records count the same
    messages; a damaged index that miscounts is found by comparing them."""
    path = miscounted_bag(tmp_path / "miscounted.bag")
    n = len(old_bag_sidecar()["frames"])
    assert count_container_frames(path)["color"] == n + 1  # the index alone cannot tell
    (problem,) = chunk_problems(path, read_bag_index(path))
    assert problem.startswith("chunk 1 of 6 (byte 4117): ")
    assert f"{COLOR_TOPIC} 2, not 3" in problem


def test_a_damaged_chunk_header(tmp_path: Path) -> None:
    data = bytearray(OLD_BAG.read_bytes())
    chunk = read_bag_index(OLD_BAG).chunks[2]
    data[chunk.chunk_pos : chunk.chunk_pos + 4] = b"\xff\xff\xff\x7f"  # its header length
    path = tmp_path / "chunk.bag"
    path.write_bytes(bytes(data))
    count_container_frames(path)  # the index at the end is intact
    problems = chunk_problems(path, read_bag_index(path))
    assert problems == [f"the record at byte {chunk.chunk_pos} claims a 2147483647-byte header"]


def test_a_byte_missing_between_chunks(tmp_path: Path) -> None:
    """A chunk that is not where the index says: every later position is off by one."""
    data = OLD_BAG.read_bytes()
    chunk = read_bag_index(OLD_BAG).chunks[3]
    path = tmp_path / "shifted.bag"
    path.write_bytes(data[: chunk.chunk_pos - 1] + data[chunk.chunk_pos :])
    with pytest.raises(EpisodeDataError, match=r"shifted\.bag: not a readable ROS1 bag"):
        read_bag_index(path)  # index_pos no longer points at the index


def test_damage_inside_a_compressed_chunk_is_found_by_reading_the_bag_whole(
    tmp_path: Path,
) -> None:
    """The index check cannot see it; decompressing every chunk (rosbags) can."""
    from raiden_platform.conversion.readers.rosbag1_full import full_read_problems

    assert full_read_problems(OLD_BAG) == []
    data = bytearray(OLD_BAG.read_bytes())
    data[len(data) // 2] ^= 0xFF  # inside an LZ4 chunk of image messages
    path = tmp_path / "damaged.bag"
    path.write_bytes(bytes(data))
    assert chunk_problems(path, read_bag_index(path)) == []
    (problem,) = full_read_problems(path)
    assert problem.startswith("unreadable after ") and "LZ4" in problem, problem
    truncated = tmp_path / "cut.bag"
    truncated.write_bytes(bytes(data[:1000]))
    (problem,) = full_read_problems(truncated)  # rosbags' own errors and asserts: one line
    assert problem.startswith("unreadable after 0 messages (")
