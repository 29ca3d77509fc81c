"""Processed episodes for the dataset tests: the session's fixture recordings (simulated rig,
three 1 s episodes, two 160x120 cameras with depth), converted once; and their H.264 parts,
exported once, for the tests whose subject is not the encoding (AV1 is tested where the
codec is the point)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest

from raiden_platform.conversion.pipeline import convert_episode
from raiden_platform.datasets.lerobot_episode import export_episode
from raiden_platform.datasets.options import ExportOptions
from raiden_platform.datasets.parts import EpisodePart
from raiden_platform.datasets.processed import load_processed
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


#: The export options of `h264_parts`: x264 is several times faster than SVT-AV1 here.
H264 = ExportOptions(vcodec="h264", crf=23)


@pytest.fixture(scope="session")
def h264_parts(
    processed_set: ProcessedSet, tmp_path_factory: pytest.TempPathFactory
) -> list[EpisodePart]:
    """Each processed episode exported once with `H264` (read-only: copy a part to change it)."""
    root = tmp_path_factory.mktemp("h264-parts")
    return [
        export_episode(load_processed(p), root / str(i), H264, f"h264-{i}")
        for i, p in enumerate(processed_set.processed)
    ]
