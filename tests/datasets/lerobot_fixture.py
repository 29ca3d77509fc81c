"""An independent LeRobot v3.0 writer and reader for cross-checking `raiden_platform.datasets`.

Written from LeRobot's documented layout (docs/source/lerobot-dataset-v3.mdx and the constants
of `lerobot/datasets/utils.py`), by another code path than ours on purpose: pandas for every
table (as LeRobot's own writer and `write_tasks` do), each video file encoded in one pass over
all its episodes (LeRobot's batch path; ours joins per-episode files by remuxing), stats from
numpy's own quantiles, and H.264. `read_episode` reads a dataset the way LeRobotDataset does:
episode offsets from meta/episodes, rows by `index`, frames by timestamp + from_timestamp.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import av
import numpy as np
import pandas as pd

FPS = 10
H, W = 16, 24
STATE = "observation.state"
CAMERA = "observation.images.front"


@dataclass
class FixtureOptions:
    lengths: tuple[int, ...] = (7, 5, 9)
    episodes_per_data_file: int = 2  # forces a second data file
    episodes_per_video_file: int = 2
    # Faults to inject, to prove the verifier notices each.
    wrong_total_frames: bool = False
    skip_episode_index: bool = False
    bad_timestamp: bool = False
    drop_video_frame: bool = False
    undeclared_task: bool = False
    wrong_pix_fmt_info: bool = False
    tasks: tuple[str, ...] = ("pick the cube", "stack the cups")
    extra: dict[str, Any] = field(default_factory=dict)


def _image(episode: int, frame: int) -> np.ndarray:
    y, x = np.mgrid[0:H, 0:W]
    return np.stack(
        [(x * 10 + frame * 7) % 256, (y * 14 + episode * 60) % 256, np.full_like(x, 128)], axis=-1
    ).astype(np.uint8)


def _stats(values: np.ndarray) -> dict[str, Any]:
    values = values.reshape(len(values), -1).astype(np.float64)
    out = {
        "min": values.min(0),
        "max": values.max(0),
        "mean": values.mean(0),
        "std": values.std(0),
        "count": np.array([len(values)]),
    }
    for q in (1, 10, 50, 90, 99):
        out[f"q{q:02d}"] = np.quantile(values, q / 100, axis=0)
    return {k: v.tolist() for k, v in out.items()}


def write_fixture(root: Path, options: FixtureOptions | None = None) -> Path:
    o = options or FixtureOptions()
    (root / "meta").mkdir(parents=True)
    rows, episodes, total = [], [], 0
    for e, length in enumerate(o.lengths):
        task = e % len(o.tasks)
        for f in range(length):
            rows.append(
                {
                    "observation.state": [float(e), float(f), 0.5],
                    "timestamp": np.float32(f / FPS),
                    "frame_index": f,
                    "episode_index": e,
                    "index": total + f,
                    "task_index": task + (9 if o.undeclared_task and e == 1 else 0),
                }
            )
        episodes.append(
            {
                "episode_index": e,
                "tasks": [o.tasks[task]],
                "length": length,
                "dataset_from_index": total,
                "dataset_to_index": total + length,
            }
        )
        total += length
    if o.bad_timestamp:
        rows[3]["timestamp"] = np.float32(rows[3]["timestamp"] + 0.01)
    frame = pd.DataFrame(rows)
    for number, start in enumerate(range(0, len(o.lengths), o.episodes_per_data_file)):
        chunk = frame[frame.episode_index.between(start, start + o.episodes_per_data_file - 1)]
        path = root / f"data/chunk-000/file-{number:03d}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        chunk.to_parquet(path, index=False)
        for e in range(start, min(start + o.episodes_per_data_file, len(o.lengths))):
            episodes[e].update({"data/chunk_index": 0, "data/file_index": number})
    for number, start in enumerate(range(0, len(o.lengths), o.episodes_per_video_file)):
        members = list(range(start, min(start + o.episodes_per_video_file, len(o.lengths))))
        path = root / f"videos/{CAMERA}/chunk-000/file-{number:03d}.mp4"
        path.parent.mkdir(parents=True, exist_ok=True)
        with av.open(str(path), "w") as out:
            stream = out.add_stream("libx264", FPS, options={"g": "1", "preset": "ultrafast"})
            stream.width, stream.height, stream.pix_fmt = W, H, "yuv420p"
            written = 0
            for e in members:
                episodes[e].update(
                    {
                        f"videos/{CAMERA}/chunk_index": 0,
                        f"videos/{CAMERA}/file_index": number,
                        f"videos/{CAMERA}/from_timestamp": written / FPS,
                    }
                )
                count = o.lengths[e] - (1 if o.drop_video_frame and e == members[-1] else 0)
                for f in range(count):
                    for packet in stream.encode(av.VideoFrame.from_ndarray(_image(e, f), "rgb24")):
                        out.mux(packet)
                episodes[e][f"videos/{CAMERA}/to_timestamp"] = (written + o.lengths[e]) / FPS
                written += count
            for packet in stream.encode(None):
                out.mux(packet)
    for e in episodes:
        e["meta/episodes/chunk_index"], e["meta/episodes/file_index"] = 0, 0
        for name, values in _stats(
            np.array([r[STATE] for r in rows if r["episode_index"] == e["episode_index"]])
        ).items():
            e[f"stats/{STATE}/{name}"] = values
    if o.skip_episode_index:
        episodes[-1]["episode_index"] += 1
    path = root / "meta/episodes/chunk-000/file-000.parquet"
    path.parent.mkdir(parents=True)
    pd.DataFrame(episodes).to_parquet(path, index=False)
    pd.DataFrame(
        {"task_index": range(len(o.tasks))}, index=pd.Index(list(o.tasks), name="task")
    ).to_parquet(root / "meta/tasks.parquet")
    features = {
        STATE: {"dtype": "float32", "shape": [3], "names": ["a", "b", "c"]},
        CAMERA: {
            "dtype": "video",
            "shape": [H, W, 3],
            "names": ["height", "width", "channels"],
            "info": {
                "video.codec": "h264",
                "video.pix_fmt": "yuv444p" if o.wrong_pix_fmt_info else "yuv420p",
                "video.fps": FPS,
                "is_depth_map": False,
            },
        },
        **{
            name: {"dtype": dtype, "shape": [1], "names": None}
            for name, dtype in (
                ("timestamp", "float32"),
                ("frame_index", "int64"),
                ("episode_index", "int64"),
                ("index", "int64"),
                ("task_index", "int64"),
            )
        },
    }
    images = np.stack([_image(r["episode_index"], r["frame_index"]) for r in rows])
    stats = {
        name: _stats(frame[name].to_numpy())
        for name in ("timestamp", "frame_index", "episode_index", "index", "task_index")
    }
    stats[STATE] = _stats(np.array([r[STATE] for r in rows]))
    channel = {
        k: np.asarray(v).reshape(3, 1, 1).tolist()
        for k, v in _stats(images.reshape(-1, 3) / 255.0).items()
        if k != "count"
    }
    stats[CAMERA] = {**channel, "count": [len(rows)]}
    (root / "meta/stats.json").write_text(json.dumps(stats))
    info = {
        "codebase_version": "v3.0",
        "robot_type": "fixture",
        "total_episodes": len(o.lengths),
        "total_frames": total + (1 if o.wrong_total_frames else 0),
        "total_tasks": len(o.tasks),
        "chunks_size": 1000,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": FPS,
        "splits": {"train": f"0:{len(o.lengths)}"},
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
        "features": features,
    }
    (root / "meta/info.json").write_text(json.dumps(info, indent=2))
    return root


def read_episode(root: Path, episode_index: int) -> dict[str, Any]:
    """One episode's rows and decoded frames, found only through the episodes table."""
    info = json.loads((root / "meta/info.json").read_text())
    episodes = pd.concat(
        pd.read_parquet(p) for p in sorted((root / "meta/episodes").glob("*/*.parquet"))
    )
    episode = episodes[episodes.episode_index == episode_index].iloc[0]
    data = pd.read_parquet(
        root
        / info["data_path"].format(
            chunk_index=episode["data/chunk_index"], file_index=episode["data/file_index"]
        )
    )
    rows = data[
        (data["index"] >= episode.dataset_from_index) & (data["index"] < episode.dataset_to_index)
    ].sort_values("index")
    tasks = pd.read_parquet(root / "meta/tasks.parquet")
    out: dict[str, Any] = {
        "rows": rows,
        "task": tasks.iloc[int(rows.task_index.iloc[0])].name,
        "videos": {},
    }
    for key, feature in info["features"].items():
        if feature["dtype"] != "video":
            continue
        path = root / info["video_path"].format(
            video_key=key,
            chunk_index=episode[f"videos/{key}/chunk_index"],
            file_index=episode[f"videos/{key}/file_index"],
        )
        wanted = [episode[f"videos/{key}/from_timestamp"] + t for t in rows.timestamp]
        depth = bool((feature.get("info") or {}).get("is_depth_map"))
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            decoded = {
                float(f.pts * stream.time_base): f.to_ndarray(
                    format="gray12le" if depth else "rgb24"
                )
                for f in container.decode(stream)
            }
        times = np.array(sorted(decoded))
        frames = []
        for t in wanted:
            nearest = times[np.argmin(np.abs(times - t))]
            assert abs(nearest - t) <= 1e-4, (key, t, nearest)  # LeRobot's tolerance_s
            frames.append(decoded[nearest])
        out["videos"][key] = np.stack(frames)
    return out
