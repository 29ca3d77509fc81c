"""For our own releases: decoded video against the processed episodes it came from.

The row's `observation.capture_time_ns.<camera>` names the processed frame it shows (by its
time in `timestamps/<camera>.npy`). Depth: decoded codes turned into millimetres as LeRobot's
linear dequantisation does must equal the PNG's millimetres (clipped to the declared range)
within half a quantum, and 0 ("no return") exactly where the PNG has 0. RGB: the PSNR of every
compared frame must reach `min_psnr_db`. A sample of rows per episode is compared (LeRobot's
stats sample: about n^0.75, at least 100 or all).

Two entry points share the comparison: `check_against_processed` on a release (the episodes
at the given positions), and `verify_part` on one episode's part as its export writes it, so
each export run checks its own episode and a release's build only reads the verdicts
(`part_verified`)."""

from __future__ import annotations

import json
from collections.abc import Callable, Collection
from contextlib import closing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import pyarrow.parquet as pq

from raiden_platform.conversion import layout
from raiden_platform.datasets import lerobot_layout as lay
from raiden_platform.datasets.features import CAPTURE_PREFIX, DEPTH_SUFFIX, IMAGE_PREFIX
from raiden_platform.datasets.parts import DATA_FILE, VIDEOS_DIR
from raiden_platform.datasets.stats import sample_indices
from raiden_platform.datasets.verify import TOLERANCE_S, Report, _episodes_table
from raiden_platform.datasets.video import codes_to_mm, depth_quantum_mm, frames_from

DEFAULT_MIN_PSNR_DB = 28.0  # AV1 at CRF 30 on the simulated cameras: 30-31 dB
#: The checks `verify_part` records in a part (bump when they change: older verdicts are
#: then not taken, and the release's build compares those episodes itself).
PART_CHECKS_VERSION = 1


def camera_of(key: str) -> str:
    """The camera of a video key (`observation.images.<camera>[_depth]`)."""
    name = key.removeprefix(IMAGE_PREFIX)
    return name.removesuffix(DEPTH_SUFFIX) if key.endswith(DEPTH_SUFFIX) else name


def psnr(a: npt.NDArray[np.uint8], b: npt.NDArray[np.uint8]) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return float("inf") if mse == 0 else 10.0 * np.log10(255.0**2 / mse)


def _frames(
    path: Path, begin: float, rows: set[int], fps: int, depth: bool, *, whole: bool = False
) -> tuple[dict[int, Any], list[float]]:
    """Decoded frames of one episode in a (shared) file, by row, and the times (s) of every
    frame decoded: from the key frame at or before the episode's start to its last wanted
    row, not the whole file (`whole`: to the file's end, as for a part's own video)."""
    out: dict[int, Any] = {}
    times: list[float] = []
    last = begin + max(rows, default=0) / fps
    with closing(frames_from(path, begin)) as frames:
        for at, frame in frames:
            times.append(at)
            row = round((at - begin) * fps)
            if row in rows and abs(at - begin - row / fps) <= TOLERANCE_S:
                out[row] = frame.to_ndarray(format="gray12le" if depth else "rgb24")
            if not whole and at > last + TOLERANCE_S:
                break
    return out, times


@dataclass
class _Tally:
    """What the comparisons found, over every episode and key compared."""

    min_psnr_db: float
    depth: list[str] = field(default_factory=list)
    rgb: list[str] = field(default_factory=list)
    worst_psnr: float = float("inf")
    pixels: int = 0
    clipped: int = 0

    def compare(
        self,
        source: Path,
        key: str,
        label: str,
        decoded: dict[int, Any],
        captured: npt.NDArray[np.int64],
        rows: Collection[int],
        depth_max_m: dict[str, Any],
    ) -> None:
        """Compare the decoded frames of `key` at `rows` with the processed PNGs they show
        (`captured[row]`: the row's capture time of the camera)."""
        is_depth, camera = key.endswith(DEPTH_SUFFIX), camera_of(key)
        times = np.load(source / layout.TIMESTAMPS_DIR / f"{camera}.npy")
        for row in sorted(rows):
            slot = int(np.searchsorted(times, captured[row]))
            frame = decoded.get(row)
            if frame is None:
                (self.depth if is_depth else self.rgb).append(f"{key} {label} row {row}: no frame")
            elif is_depth:
                self._depth(source, key, label, row, slot, camera, frame, depth_max_m)
            else:
                bgr: Any = cv2.imread(
                    str(source / layout.RGB_DIR / camera / layout.frame_file(slot))
                )
                value = psnr(np.ascontiguousarray(bgr[..., ::-1]), frame)
                self.worst_psnr = min(self.worst_psnr, value)
                if value < self.min_psnr_db:
                    self.rgb.append(
                        f"{key} {label} row {row}: PSNR {value:.1f} dB < {self.min_psnr_db} dB"
                    )

    def _depth(self, source: Path, key: str, label: str, row: int, slot: int, camera: str,
               frame: Any, depth_max_m: dict[str, Any]) -> None:  # fmt: skip
        limit_m = float(depth_max_m[camera])
        png: Any = cv2.imread(
            str(source / layout.DEPTH_DIR / camera / layout.frame_file(slot)), cv2.IMREAD_UNCHANGED
        )
        expected = np.minimum(png, round(limit_m * 1000))
        got = codes_to_mm(frame, limit_m)
        self.clipped += int((png > limit_m * 1000).sum())
        self.pixels += png.size
        bad = (np.abs(got.astype(np.int64) - expected) > depth_quantum_mm(limit_m) / 2 + 0.5) | (
            (got == 0) != (png == 0)
        )
        if bad.any():
            self.depth.append(f"{key} {label} row {row}: {int(bad.sum())} pixels off")

    def report(self, report: Report, of: str = "") -> None:
        report.add(
            "depth_round_trip",
            self.depth,
            f"{self.pixels} depth pixels exact within the quantum, 0 kept as 0, "
            f"{self.clipped} beyond the declared range clipped{of}",
        )
        report.add(
            "rgb_psnr",
            self.rgb,
            f"every compared frame >= {self.min_psnr_db} dB (lowest {self.worst_psnr:.1f} dB){of}",
        )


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
    tally = _Tally(min_psnr_db)
    tables: dict[str, Any] = {}
    compared = 0
    for position, (meta, episode) in enumerate(zip(raiden["episodes"], episodes, strict=True)):
        if deep is not None and position not in deep:
            continue
        compared += 1
        source = processed_dir(str(meta["episode_id"]))
        if source is None:
            tally.depth.append(f"episode {meta['episode_id']}: processed files not found")
            continue
        data_path = str(info["data_path"]).format(
            chunk_index=episode["data/chunk_index"], file_index=episode["data/file_index"]
        )
        if data_path not in tables:
            tables[data_path] = pq.read_table(root / data_path)
        data = tables[data_path]
        start = int(episode["dataset_from_index"])
        length = int(episode["length"])
        rows = set(sample_indices(length))
        index = data.column("index").to_numpy()
        label = f"episode {episode['episode_index']}"
        for key in keys:
            captured = data.column(CAPTURE_PREFIX + camera_of(key)).to_numpy()
            video = root / str(info["video_path"]).format(
                video_key=key,
                chunk_index=episode[f"videos/{key}/chunk_index"],
                file_index=episode[f"videos/{key}/file_index"],
            )
            begin = float(episode[f"videos/{key}/from_timestamp"])
            decoded, _ = _frames(video, begin, rows, fps, key.endswith(DEPTH_SUFFIX))
            tally.compare(
                source, key, label, decoded,
                captured[np.searchsorted(index, start + np.arange(length))],
                rows, meta["depth_max_m"],
            )  # fmt: skip
    of = f" ({compared} of {len(episodes)} episodes: the rest checked before)" if deep else ""
    if deep is not None and not deep:
        of = " (no episode to compare here: each was checked by its export or passed before)"
    tally.report(report, of)


def verify_part(
    part_dir: Path,
    meta: dict[str, Any],
    source: Path,
    *,
    min_psnr_db: float = DEFAULT_MIN_PSNR_DB,
) -> tuple[Report, dict[str, Any]]:
    """The checks on one episode's frames, on its part (at `part_dir`, described by `meta`,
    the part.json it will have) against its processed episode at `source`: every video
    decodes to exactly `length` frames 1/fps apart from 0, and the `depth_round_trip` and
    `rgb_psnr` comparisons on the sampled rows. A release joins a part's packets unchanged
    (`video.concatenate`), so these hold for the episode in any release built from it.
    Returns the report and the verdict a part records of it (part.json's `verification`)."""
    report = Report(part_dir, episodes=1, frames=int(meta["length"]))
    fps, length = int(meta["fps"]), int(meta["length"])
    data = pq.read_table(part_dir / DATA_FILE)
    keys = [k for k, v in meta["features"].items() if v["dtype"] == "video"]
    rows = set(sample_indices(length))
    tally = _Tally(min_psnr_db)
    spacing: list[str] = []
    for key in keys:
        captured = data.column(CAPTURE_PREFIX + camera_of(key)).to_numpy()
        video = part_dir / VIDEOS_DIR / f"{key}.mp4"
        decoded, times = _frames(video, 0.0, rows, fps, key.endswith(DEPTH_SUFFIX), whole=True)
        expected = np.arange(length) / fps
        if len(times) != length:
            spacing.append(f"{key}: {len(times)} frames decoded, length {length}")
        elif length and float(np.max(np.abs(np.array(times) - expected))) > TOLERANCE_S:
            spacing.append(f"{key}: frames not at k/{fps} s from 0")
        tally.compare(source, key, "episode", decoded, captured,
                      rows, meta["depth_max_m"])  # fmt: skip
    report.add("video_frames", spacing, f"{length} frames decoded in each of {len(keys)} keys")
    tally.report(report)
    record = {
        "version": PART_CHECKS_VERSION,
        "passed": report.passed,
        "min_psnr_db": min_psnr_db,
        "lowest_psnr_db": None if tally.worst_psnr == float("inf") else tally.worst_psnr,
        "checks": [{"name": c.name, "passed": c.passed, "detail": c.detail} for c in report.checks],
    }
    return report, record


def part_verified(meta: dict[str, Any], min_psnr_db: float = DEFAULT_MIN_PSNR_DB) -> bool:
    """Whether a part's own verification (made by its export) passed with checks at least as
    strict as these: then a release's build need not decode and compare its frames again.
    A verdict of another shape (no floor, a null or non-numeric one) is not taken."""
    record = meta.get("verification")
    if not isinstance(record, dict):
        return False
    floor = record.get("min_psnr_db")
    return (
        record.get("version") == PART_CHECKS_VERSION
        and record.get("passed") is True
        and isinstance(floor, int | float)
        and not isinstance(floor, bool)
        and float(floor) >= min_psnr_db
    )


def still_to_compare(
    metas: list[dict[str, Any]],
    export_keys: list[str],
    untrusted: Collection[int],
    *,
    min_psnr_db: float = DEFAULT_MIN_PSNR_DB,
) -> set[int]:
    """Of the positions `untrusted` (no published release holds their export), those whose
    part has no passing verification of its own (`part_verified`: an older part, or one
    exported without it) or is not the export the release has there (its part.json names
    another key than `export_keys[i]`: its verdict is another export's): a release's build
    decodes and compares these itself."""
    return {
        i
        for i in untrusted
        if metas[i].get("export_key") != export_keys[i] or not part_verified(metas[i], min_psnr_db)
    }


def export_media_note(
    metas: list[dict[str, Any]],
    untrusted: Collection[int],
    deep: Collection[int],
    *,
    min_psnr_db: float = DEFAULT_MIN_PSNR_DB,
) -> str:
    """What a release's build took of its parts' verdicts (a note, not a check): how many
    episodes their exports verified, how many it compares itself, how many passed before."""
    verified = [i for i in untrusted if i not in deep]
    worst = [
        float(metas[i]["verification"]["lowest_psnr_db"])
        for i in verified
        if isinstance(metas[i]["verification"].get("lowest_psnr_db"), int | float)
    ]
    lowest = f", lowest RGB PSNR {min(worst):.1f} dB" if worst else ""
    return (
        f"{len(verified)} of {len(metas)} episodes' frames checked against their processed "
        f"PNGs by their own export (frames, depth round trip, RGB PSNR >= {min_psnr_db} dB"
        f"{lowest}); {len(deep)} compared here, {len(metas) - len(untrusted)} passed before"
    )
