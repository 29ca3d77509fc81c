"""For our own releases: decoded video against the processed episodes it came from.

The row's `observation.capture_time_ns.<camera>` names the processed frame it shows (by its
time in `timestamps/<camera>.npy`). Depth: decoded codes turned into millimetres as LeRobot's
linear dequantisation does must equal the PNG's millimetres (clipped to the declared range)
within half a quantum, and 0 ("no return") exactly where the PNG has 0. RGB: the PSNR of every
compared frame must reach `min_psnr_db`. A sample of rows per episode is compared (LeRobot's
stats sample: about n^0.75, at least 100 or all)."""

from __future__ import annotations

import json
from collections.abc import Callable, Collection
from contextlib import closing
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import pyarrow.parquet as pq

from raiden_platform.conversion import layout
from raiden_platform.datasets import lerobot_layout as lay
from raiden_platform.datasets.features import CAPTURE_PREFIX, DEPTH_SUFFIX, IMAGE_PREFIX
from raiden_platform.datasets.stats import sample_indices
from raiden_platform.datasets.verify import TOLERANCE_S, Report, _episodes_table
from raiden_platform.datasets.video import codes_to_mm, depth_quantum_mm, frames_from

DEFAULT_MIN_PSNR_DB = 28.0  # AV1 at CRF 30 on the simulated cameras: 30-31 dB


def psnr(a: npt.NDArray[np.uint8], b: npt.NDArray[np.uint8]) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return float("inf") if mse == 0 else 10.0 * np.log10(255.0**2 / mse)


def _frames(path: Path, begin: float, rows: set[int], fps: int, depth: bool) -> dict[int, Any]:
    """Decoded frames of one episode in a (shared) file, by row: from the key frame at or
    before the episode's start to its last wanted row, not the whole file."""
    out: dict[int, Any] = {}
    last = begin + max(rows, default=0) / fps
    with closing(frames_from(path, begin)) as frames:
        for at, frame in frames:
            row = round((at - begin) * fps)
            if row in rows and abs(at - begin - row / fps) <= TOLERANCE_S:
                out[row] = frame.to_ndarray(format="gray12le" if depth else "rgb24")
            if at > last + TOLERANCE_S:
                break
    return out


def check_against_processed(
    report: Report,
    root: Path,
    processed_dir: Callable[[str], Path | None],
    *,
    min_psnr_db: float = DEFAULT_MIN_PSNR_DB,
    deep: Collection[int] | None = None,
) -> None:
    """Add the `depth_round_trip` and `rgb_psnr` checks (our releases only), on the episodes
    at the positions `deep` (None: every episode)."""
    raiden = json.loads((root / lay.RAIDEN_PATH).read_text())
    info = json.loads((root / lay.INFO_PATH).read_text())
    fps = int(info["fps"])
    keys = [k for k, v in info["features"].items() if v["dtype"] == "video"]
    episodes = _episodes_table(root).sort_by("episode_index").to_pylist()
    depth_problems: list[str] = []
    rgb_problems: list[str] = []
    worst_psnr, pixels, clipped = float("inf"), 0, 0
    tables: dict[str, Any] = {}
    compared = 0
    for position, (meta, episode) in enumerate(zip(raiden["episodes"], episodes, strict=True)):
        if deep is not None and position not in deep:
            continue
        compared += 1
        source = processed_dir(str(meta["episode_id"]))
        if source is None:
            depth_problems.append(f"episode {meta['episode_id']}: processed files not found")
            continue
        data_path = str(info["data_path"]).format(
            chunk_index=episode["data/chunk_index"], file_index=episode["data/file_index"]
        )
        if data_path not in tables:
            tables[data_path] = pq.read_table(root / data_path)
        data = tables[data_path]
        start = int(episode["dataset_from_index"])
        rows = set(sample_indices(int(episode["length"])))
        index = data.column("index").to_numpy()
        for key in keys:
            is_depth = key.endswith(DEPTH_SUFFIX)
            camera = key.removeprefix(IMAGE_PREFIX).removesuffix(DEPTH_SUFFIX if is_depth else "")
            times = np.load(source / layout.TIMESTAMPS_DIR / f"{camera}.npy")
            captured = data.column(CAPTURE_PREFIX + camera).to_numpy()
            video = root / str(info["video_path"]).format(
                video_key=key,
                chunk_index=episode[f"videos/{key}/chunk_index"],
                file_index=episode[f"videos/{key}/file_index"],
            )
            decoded = _frames(
                video, float(episode[f"videos/{key}/from_timestamp"]), rows, fps, is_depth
            )
            for row in sorted(rows):
                slot = int(np.searchsorted(times, captured[np.searchsorted(index, start + row)]))
                frame = decoded.get(row)
                if frame is None:
                    (depth_problems if is_depth else rgb_problems).append(
                        f"{key} episode {episode['episode_index']} row {row}: no frame"
                    )
                    continue
                if is_depth:
                    limit_m = float(meta["depth_max_m"][camera])
                    png: Any = cv2.imread(
                        str(source / layout.DEPTH_DIR / camera / layout.frame_file(slot)),
                        cv2.IMREAD_UNCHANGED,
                    )
                    expected = np.minimum(png, round(limit_m * 1000))
                    got = codes_to_mm(frame, limit_m)
                    clipped += int((png > limit_m * 1000).sum())
                    pixels += png.size
                    bad = (
                        np.abs(got.astype(np.int64) - expected)
                        > depth_quantum_mm(limit_m) / 2 + 0.5
                    ) | ((got == 0) != (png == 0))
                    if bad.any():
                        depth_problems.append(
                            f"{key} episode {episode['episode_index']} row "
                            f"{row}: {int(bad.sum())} pixels off"
                        )
                else:
                    bgr: Any = cv2.imread(
                        str(source / layout.RGB_DIR / camera / layout.frame_file(slot))
                    )
                    rgb = bgr[..., ::-1]
                    value = psnr(np.ascontiguousarray(rgb), frame)
                    worst_psnr = min(worst_psnr, value)
                    if value < min_psnr_db:
                        rgb_problems.append(
                            f"{key} episode {episode['episode_index']} row "
                            f"{row}: PSNR {value:.1f} dB < {min_psnr_db} dB"
                        )
    of = f" ({compared} of {len(episodes)} episodes: the rest passed before)" if deep else ""
    if deep is not None and not deep:
        of = " (no episode to compare: every one passed before)"
    report.add(
        "depth_round_trip",
        depth_problems,
        f"{pixels} depth pixels exact within the quantum, 0 kept as 0, "
        f"{clipped} beyond the declared range clipped{of}",
    )
    report.add(
        "rgb_psnr",
        rgb_problems,
        f"every compared frame >= {min_psnr_db} dB (lowest {worst_psnr:.1f} dB){of}",
    )
