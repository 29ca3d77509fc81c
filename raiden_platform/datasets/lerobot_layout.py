"""LeRobot dataset v3.0 as its code defines it (`CODEBASE_VERSION = "v3.0"` in
`lerobot/datasets/dataset_metadata.py`; paths and defaults in `lerobot/datasets/utils.py`):
the names and templates both the writer and the verifier use."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

CODEBASE_VERSION = "v3.0"
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
EPISODES_DIR = "meta/episodes"
RAIDEN_PATH = "meta/raiden.json"  # ours: provenance; LeRobot ignores files it does not know
CHUNK_FILE = "chunk-{chunk_index:03d}/file-{file_index:03d}"
EPISODES_PATH = EPISODES_DIR + "/" + CHUNK_FILE + ".parquet"
DATA_PATH = "data/" + CHUNK_FILE + ".parquet"
VIDEO_PATH = "videos/{video_key}/" + CHUNK_FILE + ".mp4"
TIMESTAMP_TOLERANCE_S = 1e-4  # LeRobotDataset's default tolerance_s


def next_file(chunk_index: int, file_index: int, chunks_size: int) -> tuple[int, int]:
    """The file after (chunk, file): a chunk directory holds `chunks_size` files."""
    if file_index == chunks_size - 1:
        return chunk_index + 1, 0
    return chunk_index, file_index + 1


def write_tasks(path: Path, tasks: list[str]) -> None:
    """meta/tasks.parquet as pandas writes a frame indexed by "task" with a `task_index`
    column (LeRobot reads it with pandas and looks tasks up by that index)."""
    table = pa.table(
        {
            "task_index": pa.array(range(len(tasks)), pa.int64()),
            "task": pa.array(tasks, pa.string()),
        }
    )
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [
            {
                "name": None,
                "field_name": None,
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": {"encoding": "UTF-8"},
            }
        ],
        "columns": [
            {
                "name": "task_index",
                "field_name": "task_index",
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {
                "name": "task",
                "field_name": "task",
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": None,
            },
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.3",
    }
    table = table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path)


def read_tasks(path: Path) -> dict[int, str]:
    """task_index -> task, from the index column pandas wrote (named "task" or given by the
    pandas metadata)."""
    table = pq.read_table(path)
    names = table.column_names
    index_name = "task"
    meta = (table.schema.metadata or {}).get(b"pandas")
    if meta:
        index_columns = json.loads(meta).get("index_columns") or []
        if index_columns and isinstance(index_columns[0], str):
            index_name = index_columns[0]
    if "task_index" not in names or index_name not in names:
        raise ValueError(f"columns {names}: expected task_index and {index_name!r}")
    indices = table.column("task_index").to_pylist()
    return dict(zip(indices, table.column(index_name).to_pylist(), strict=True))


def info_json(
    *,
    fps: int,
    features: dict[str, Any],
    total_episodes: int,
    total_frames: int,
    total_tasks: int,
    chunks_size: int,
    data_mb: int,
    video_mb: int,
    robot_type: str | None,
    has_video: bool,
) -> dict[str, Any]:
    """meta/info.json, in the order of LeRobot's `DatasetInfo` fields."""
    return {
        "codebase_version": CODEBASE_VERSION,
        "fps": fps,
        "features": features,
        "total_episodes": total_episodes,
        "total_frames": total_frames,
        "total_tasks": total_tasks,
        "chunks_size": chunks_size,
        "data_files_size_in_mb": data_mb,
        "video_files_size_in_mb": video_mb,
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH if has_video else None,
        "robot_type": robot_type,
        "splits": {"train": f"0:{total_episodes}"},
    }
