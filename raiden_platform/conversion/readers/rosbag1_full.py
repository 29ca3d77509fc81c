"""A ROS1 bag read whole with the `rosbags` library: every chunk decompressed (its LZ4 frame's
content checksum checked) and every message record parsed. The index check
(`rosbag1_index.chunk_problems`) reads only the index records; damage inside a compressed
chunk shows only here (measured in docs/benchmarks.md: on 200 damaged copies of the two
real D435 bags this finds 198, the index check 76, at about 9x its cost).

`rosbags` raises its own `ReaderError`, bare `assert`s, and whatever lz4, struct or a
decoder raise: all of them become one problem line naming the file."""

from __future__ import annotations

import logging
from pathlib import Path

logger = logging.getLogger(__name__)


def full_read_problems(path: Path) -> list[str]:
    """What reading every message of the bag at `path` runs into (empty when it reads)."""
    from rosbags.rosbag1 import Reader  # loaded only when a bag is checked

    messages = 0
    try:
        with Reader(path) as reader:
            for _ in reader.messages():
                messages += 1
    except Exception as exc:  # ReaderError, AssertionError, lz4's RuntimeError, struct.error
        logger.debug("reading %s whole failed", path, exc_info=exc)
        detail = str(exc).strip().splitlines()[0] if str(exc).strip() else "no message"
        return [f"unreadable after {messages} messages ({type(exc).__name__}: {detail})"]
    return []
