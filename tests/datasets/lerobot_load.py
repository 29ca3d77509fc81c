"""Run by a Python with `lerobot` installed (not the project's): load a LeRobot v3.0 release
with `LeRobotDataset(repo_id=..., root=...)` offline, take every frame (videos decoded by
LeRobot's own decoder) and save what it returned to an .npz the project's side compares.

    python lerobot_load.py ROOT OUT.npz BACKEND     # BACKEND: pyav, torchcodec or default

Imports nothing of the project (the project's venv has no lerobot or torch, this one has
no project). Prints one JSON line: lerobot's version, the backend used, counts. Exits 3 when
the decoder asked for cannot run here (torchcodec needs FFmpeg's shared libraries).
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

os.environ["HF_HUB_OFFLINE"] = "1"  # before any Hugging Face import: never the network
os.environ["HF_DATASETS_OFFLINE"] = "1"

import lerobot
import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.utils.import_utils import get_safe_default_video_backend

UNAVAILABLE = 3  # the exit status when the asked-for decoder cannot run here


def main() -> None:
    root, out, backend = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3]
    chosen = get_safe_default_video_backend() if backend == "default" else backend
    if chosen == "torchcodec" and get_safe_default_video_backend() != "torchcodec":
        print("torchcodec cannot load FFmpeg's shared libraries here", file=sys.stderr)
        sys.exit(UNAVAILABLE)
    dataset = LeRobotDataset(repo_id="raiden/load-check", root=root, video_backend=chosen,
                             return_uint8=True, depth_output_unit="mm")  # fmt: skip
    video_keys = list(dataset.meta.video_keys)
    columns: dict[str, list[object]] = {}
    for index in range(len(dataset)):  # every frame, in order
        item = dataset[index]
        for key, value in item.items():
            if hasattr(value, "numpy"):
                columns.setdefault(key, []).append(value.numpy())
            elif isinstance(value, (int, float)):
                columns.setdefault(key, []).append(np.asarray(value))
    arrays = {key: np.stack(values) for key, values in columns.items()}
    lengths = [int(e["length"]) for e in dataset.meta.episodes]
    np.savez(out, **arrays, episode_lengths=np.asarray(lengths))
    print(json.dumps({
        "lerobot": lerobot.__version__,
        "backend": chosen,
        "frames": len(dataset),
        "episodes": dataset.num_episodes,
        "fps": dataset.fps,
        "video_keys": video_keys,
        "depth_keys": sorted(getattr(dataset.meta, "depth_keys", [])),
    }))  # fmt: skip


if __name__ == "__main__":
    main()
