"""A LeRobot v3.0 dataset from episode parts, without re-encoding: rows into data files and
videos into video files that roll over by size (LeRobot's rule: a new file when the current
one plus the next episode would reach the limit), episodes located only through the episodes
table's offsets, stats aggregated, and `manifest.json` written last. Built in a staging dir
and renamed, so the directory is whole or absent."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from raiden_platform.datasets import WRITER_VERSION, stats
from raiden_platform.datasets import lerobot_layout as lay
from raiden_platform.datasets.features import LOWDIM_FEATURES, RELEASE_COLUMNS
from raiden_platform.datasets.parts import (
    DATA_FILE,
    EpisodePart,
    part_problems,
    staged,
    write_manifest,
)
from raiden_platform.datasets.video import concatenate
from raiden_platform.errors import DatasetError

MB = 1024 * 1024
LOWDIM_OPTIONAL = tuple(f.key for f in LOWDIM_FEATURES)
_ENCODER_INFO = {
    "video.g",
    "video.crf",
    "video.preset",
    "video.fast_decode",
    "video.video_backend",
    "video.extra_options",
}


@dataclass(frozen=True)
class ReleaseInfo:
    """What the release says about itself (meta/raiden.json) and LeRobot's file sizes."""

    dataset: str
    version: int
    content_key: str
    robot_type: str
    chunks_size: int = 1000
    data_files_size_in_mb: int = 100
    video_files_size_in_mb: int = 200
    episode_ids: list[str] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class WrittenRelease:
    path: Path
    episodes: int
    frames: int
    rows: list[tuple[int, int]]  # per episode: dataset_from_index, dataset_to_index
    max_time_error_ns: int
    filled_rows: int
    size_bytes: int


def _same_features(parts: list[EpisodePart]) -> dict[str, Any]:
    def shape(features: dict[str, Any]) -> dict[str, Any]:
        return {
            key: {k: v for k, v in value.items() if k != "info"}
            | {"info": {k: v for k, v in value.get("info", {}).items() if k not in _ENCODER_INFO}}
            for key, value in features.items()
        }

    # A feature some episodes lack (poses of episodes converted before kinematics) is left
    # out of the release: LeRobot needs every row to have every feature.
    optional = set(LOWDIM_OPTIONAL)
    common = {
        key: value
        for key, value in parts[0].features.items()
        if key not in optional or all(key in part.features for part in parts)
    }

    def kept(features: dict[str, Any]) -> dict[str, Any]:
        return {k: v for k, v in features.items() if k in common or k not in optional}

    first = kept(parts[0].features)
    for part in parts[1:]:
        if shape(kept(part.features)) != shape(first):
            raise DatasetError(
                f"episode {part.meta['episode_id']} has other features than episode "
                f"{parts[0].meta['episode_id']} (cameras, sizes or joints differ): a release "
                "needs one layout; narrow the selection"
            )
        if part.meta["fps"] != parts[0].meta["fps"]:
            raise DatasetError(
                f"episode {part.meta['episode_id']} runs at {part.meta['fps']} fps, not "
                f"{parts[0].meta['fps']}; narrow the selection"
            )
    return first


class _Rolling:
    """Which (chunk, file) the next episode of one stream goes into."""

    def __init__(self, limit_mb: int, chunks_size: int) -> None:
        self.limit = limit_mb * MB
        self.chunks_size = chunks_size
        self.chunk, self.file, self.size, self.count = 0, 0, 0, 0

    def place(self, size: int) -> tuple[int, int]:
        if self.count and self.size + size >= self.limit:
            self.chunk, self.file = lay.next_file(self.chunk, self.file, self.chunks_size)
            self.size, self.count = 0, 0
        self.size += size
        self.count += 1
        return self.chunk, self.file


def _write_data(
    parts: list[EpisodePart],
    root: Path,
    info: ReleaseInfo,
    task_index: dict[str, int],
    episode_rows: list[dict[str, Any]],
    feature_order: list[str],
) -> list[dict[str, Any]]:
    rolling = _Rolling(info.data_files_size_in_mb, info.chunks_size)
    writer: pq.ParquetWriter | None = None
    where: tuple[int, int] | None = None
    start = 0
    extra_stats = []
    try:
        for position, part in enumerate(parts):
            table = pq.read_table(part.path / DATA_FILE)
            n = table.num_rows
            columns = {
                "episode_index": np.full(n, position, np.int64),
                "index": np.arange(start, start + n, dtype=np.int64),
                "task_index": np.full(n, task_index[part.task], np.int64),
            }
            for name in RELEASE_COLUMNS:
                table = table.append_column(name, pa.array(columns[name]))
            table = table.select([c for c in feature_order if c in table.column_names])
            placed = rolling.place((part.path / DATA_FILE).stat().st_size)
            if placed != where:
                if writer is not None:
                    writer.close()
                path = root / lay.DATA_PATH.format(chunk_index=placed[0], file_index=placed[1])
                path.parent.mkdir(parents=True, exist_ok=True)
                writer = pq.ParquetWriter(path, table.schema, compression="snappy")
                where = placed
            assert writer is not None
            writer.write_table(table)  # one row group per episode
            episode_rows[position].update(
                {
                    "data/chunk_index": placed[0],
                    "data/file_index": placed[1],
                    "dataset_from_index": start,
                    "dataset_to_index": start + n,
                }
            )
            extra_stats.append({name: stats.column_stats(columns[name]) for name in columns})
            start += n
    finally:
        if writer is not None:
            writer.close()
    return extra_stats


def _write_videos(
    parts: list[EpisodePart],
    root: Path,
    info: ReleaseInfo,
    key: str,
    episode_rows: list[dict[str, Any]],
) -> None:
    rolling = _Rolling(info.video_files_size_in_mb, info.chunks_size)
    groups: dict[tuple[int, int], list[int]] = {}
    for position, part in enumerate(parts):
        groups.setdefault(rolling.place(part.video(key).stat().st_size), []).append(position)
    for (chunk, file), positions in groups.items():
        target = root / lay.VIDEO_PATH.format(video_key=key, chunk_index=chunk, file_index=file)
        starts = concatenate([parts[p].video(key) for p in positions], target)
        for position, begin in zip(positions, starts, strict=True):
            duration = float(parts[position].meta["videos"][key]["duration_s"])
            episode_rows[position].update(
                {
                    f"videos/{key}/chunk_index": chunk,
                    f"videos/{key}/file_index": file,
                    f"videos/{key}/from_timestamp": begin,
                    f"videos/{key}/to_timestamp": begin + duration,
                }
            )


def _write_episodes(root: Path, info: ReleaseInfo, episode_rows: list[dict[str, Any]]) -> None:
    rolling = _Rolling(info.data_files_size_in_mb, info.chunks_size)
    files: dict[tuple[int, int], list[dict[str, Any]]] = {}
    for row in episode_rows:
        placed = rolling.place(len(json.dumps(row)))
        row["meta/episodes/chunk_index"], row["meta/episodes/file_index"] = placed
        files.setdefault(placed, []).append(row)
    for (chunk, file), rows in files.items():
        path = root / lay.EPISODES_PATH.format(chunk_index=chunk, file_index=file)
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.Table.from_pylist(rows), path, compression="snappy")


def write_release(
    parts: list[EpisodePart],
    target: Path,
    info: ReleaseInfo,
    *,
    progress: Callable[[str], None] | None = None,
) -> WrittenRelease:
    """Write the LeRobot v3.0 dataset of `parts` (in order) at `target`."""
    if not parts:
        raise DatasetError("a release needs at least one episode")
    for part in parts:
        problems = part_problems(part)
        if problems:
            raise DatasetError(
                f"{part.path}: the episode part is not as exported ({problems[0]}); delete it "
                "(and its copy in the store) to export it again"
            )
    features = _same_features(parts)
    feature_order = list(features)
    video_keys = [k for k, v in features.items() if v["dtype"] == "video"]
    tasks = list(dict.fromkeys(part.task for part in parts))
    task_index = {task: i for i, task in enumerate(tasks)}
    with staged(target) as staging:
        episode_rows: list[dict[str, Any]] = [
            {"episode_index": p, "tasks": [part.task], "length": part.length}
            for p, part in enumerate(parts)
        ]
        extra = _write_data(parts, staging, info, task_index, episode_rows, feature_order)
        for key in video_keys:
            if progress is not None:
                progress(key)
            _write_videos(parts, staging, info, key, episode_rows)
        per_episode = []
        for position, part in enumerate(parts):
            episode_stats = {**stats.from_json(part.stats), **extra[position]}
            episode_stats = {k: v for k, v in episode_stats.items() if k in features}
            per_episode.append(episode_stats)
            for feature, values in stats.to_json(episode_stats).items():
                for name, value in values.items():
                    episode_rows[position][f"stats/{feature}/{name}"] = value
        _write_episodes(staging, info, episode_rows)
        lay.write_tasks(staging / lay.TASKS_PATH, tasks)
        frames = sum(part.length for part in parts)
        meta = lay.info_json(
            fps=int(parts[0].meta["fps"]),
            features=features,
            total_episodes=len(parts),
            total_frames=frames,
            total_tasks=len(tasks),
            chunks_size=info.chunks_size,
            data_mb=info.data_files_size_in_mb,
            video_mb=info.video_files_size_in_mb,
            robot_type=info.robot_type,
            has_video=bool(video_keys),
        )
        (staging / lay.INFO_PATH).write_text(json.dumps(meta, indent=4))
        aggregated = stats.to_json(stats.aggregate_all(per_episode))
        (staging / lay.STATS_PATH).write_text(json.dumps(aggregated, indent=1))
        max_error = max(int(p.meta["max_time_error_ns"]) for p in parts)
        filled = sum(int(p.meta["filled_rows"]) for p in parts)
        provenance = {
            "dataset": info.dataset,
            "version": info.version,
            "content_key": info.content_key,
            "writer_version": WRITER_VERSION,
            "max_time_error_ns": max_error,
            "filled_rows": filled,
            "episodes": [
                {
                    "episode_index": i,
                    "episode_id": p.meta["episode_id"],
                    "conversion_key": p.meta["conversion_key"],
                    "export_key": p.export_key,
                    "source_frames": p.meta["source_frames"],
                    "keep_ranges": p.meta.get("keep_ranges"),
                    "filled_rows": p.meta["filled_rows"],
                    "max_time_error_ns": p.meta["max_time_error_ns"],
                    "depth_max_m": p.meta["depth_max_m"],
                }
                for i, p in enumerate(parts)
            ],
            **info.extra,
        }
        (staging / lay.RAIDEN_PATH).write_text(json.dumps(provenance, indent=1))
        manifest = write_manifest(
            staging, dataset=info.dataset, version=info.version, content_key=info.content_key
        )
    rows = [(int(r["dataset_from_index"]), int(r["dataset_to_index"])) for r in episode_rows]
    size = sum(int(f["bytes"]) for f in manifest["files"])
    return WrittenRelease(target, len(parts), frames, rows, max_error, filled, size)
