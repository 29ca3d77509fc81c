"""Processed episodes for the dataset tests: the session's fixture recordings (simulated rig,
three 1 s episodes, two 160x120 cameras with depth), converted once."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest

from raiden_platform.conversion.pipeline import convert_episode
from tests.fixtures.episodes import RecordedEpisodes


@dataclass(frozen=True)
class ProcessedSet:
    root: Path  # a data dir: raw/ and processed/
    processed: list[Path]


@pytest.fixture(scope="session")
def processed_set(
    fixture_episodes: RecordedEpisodes, tmp_path_factory: pytest.TempPathFactory
) -> ProcessedSet:
    root = tmp_path_factory.mktemp("dataset-inputs")
    raw_dirs = fixture_episodes.copy_to(root)
    processed = []
    for raw in raw_dirs:
        out = root / "processed" / raw.relative_to(root / "raw")
        convert_episode(raw, out)
        processed.append(out)
    return ProcessedSet(root, processed)
