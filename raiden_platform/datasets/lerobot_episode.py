"""Export one processed episode as a part (`parts`): rows on the LeRobot time axis (the gap
rule of `timeline`), one video per camera (RGB) and per depth camera, and the episode's
stats; only the frames review keeps (`keep_ranges`), when it set any. The part appears whole
(staged, then renamed) or not at all."""

from __future__ import annotations

import json
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from itertools import islice
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.parquet as pq

from raiden_platform.conversion import layout
from raiden_platform.datasets import WRITER_VERSION, features, stats
from raiden_platform.datasets.options import ExportOptions
from raiden_platform.datasets.parts import (
    DATA_FILE,
    PART_FILE,
    VIDEOS_DIR,
    EpisodePart,
    load_part,
    staged,
    write_manifest,
)
from raiden_platform.datasets.processed import ProcessedEpisode
from raiden_platform.datasets.timeline import Timeline, build_kept_timeline
from raiden_platform.datasets.verify_media import DEFAULT_MIN_PSNR_DB, verify_part
from raiden_platform.datasets.video import StreamSettings, StreamWriter, depth_codes, probe
from raiden_platform.errors import DatasetError

#: Called with (frames encoded so far, frames to encode) across the episode's videos.
FrameProgress = Callable[[int, int], None]
#: PNGs decoded ahead of each encoder (a few frames: enough to ride out a slow decode).
PREFETCH = 4


def episode_fps(episode: ProcessedEpisode) -> int:
    period_ns = float(episode.metadata.get("period_ns") or 0)
    if period_ns <= 0:
        raise DatasetError(f"{episode.path}: metadata.json has no period_ns")
    return max(1, round(1e9 / period_ns))


def _camera_rows(capture_ns: npt.NDArray[np.int64], source: npt.NDArray[np.int64]) -> Any:
    """Per export row, the slot whose frame the camera shows: the row's own slot, or the last
    earlier one with a frame (a flagged slot has none), or the first one with a frame."""
    slots = np.arange(len(capture_ns))
    present = capture_ns >= 0
    if not present.any():
        raise DatasetError("a camera has no frame at all in the episode")
    last = np.maximum.accumulate(np.where(present, slots, -1))
    last = np.where(last < 0, int(np.argmax(present)), last)
    return last[source]


def _table(
    episode: ProcessedEpisode, timeline: Timeline, fps: int, rows_of: dict[str, Any]
) -> tuple[pa.Table, dict[str, Any]]:
    """The episode's columns (arrow) and their values (numpy, for the stats)."""
    source = timeline.source
    values: dict[str, Any] = {}
    for feature in features.lowdim_features(episode):
        array = np.asarray(episode.lowdim[feature.array]).reshape(episode.frames, -1)
        values[feature.key] = array[source].astype(np.float32)
    filled = timeline.filled.copy()
    for camera in episode.cameras:
        shown = rows_of[camera.name]
        filled |= shown != source
        values[features.CAPTURE_PREFIX + camera.name] = episode.capture_ns[camera.name][shown]
        sync = np.asarray(episode.lowdim[layout.SYNC_ERROR_PREFIX + camera.name], np.int64)
        values[features.SYNC_PREFIX + camera.name] = sync[shown]
    values[features.FILLED] = filled
    frame_index = np.arange(timeline.length, dtype=np.int64)
    values["timestamp"] = (frame_index / fps).astype(np.float32)
    values["frame_index"] = frame_index
    columns = {}
    for key, array in values.items():
        if array.ndim == 2:
            flat = pa.array(array.reshape(-1))
            columns[key] = pa.FixedSizeListArray.from_arrays(flat, array.shape[1])
        else:
            columns[key] = pa.array(array)
    return pa.table(columns), values


class _VideoJob:
    """Encode one video feature of the episode, and sample its frames for the stats."""

    def __init__(
        self,
        episode: ProcessedEpisode,
        key: str,
        camera: str,
        is_depth: bool,
        rows: Any,
        options: ExportOptions,
    ) -> None:
        self.episode, self.key, self.camera, self.is_depth = episode, key, camera, is_depth
        self.rows = rows
        self.depth_max_m = options.depth_max_for(camera)
        self.settings = (
            StreamSettings.depth(options, self.depth_max_m)
            if is_depth
            else StreamSettings.rgb(options)
        )

    def _read(self, slot: int) -> npt.NDArray[Any]:
        path = (self.episode.depth_file if self.is_depth else self.episode.rgb_file)(
            self.camera, slot
        )
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED if self.is_depth else cv2.IMREAD_COLOR)
        if image is None:
            raise DatasetError(f"{path}: missing or not a readable PNG")
        return np.asarray(image)

    def run(self, target: Path, fps: int, tick: Callable[[], None]) -> dict[str, Any]:
        info = next(c for c in self.episode.cameras if c.name == self.camera)
        writer = StreamWriter(target, self.settings, fps, info.width, info.height)
        wanted = set(stats.sample_indices(len(self.rows)))
        samples = []
        image: npt.NDArray[Any] | None = None
        current = -1
        # PNGs are decoded PREFETCH frames ahead on another thread (OpenCV releases the GIL),
        # so decoding overlaps the encoder and a slow decode does not stall it.
        reader = ThreadPoolExecutor(1, thread_name_prefix=f"read-{self.key}")
        slots = self.rows.tolist()  # non-decreasing: each slot's rows are consecutive
        distinct = iter(dict.fromkeys(slots))
        ahead: deque[Future[npt.NDArray[Any]]] = deque(
            reader.submit(self._read, slot) for slot in islice(distinct, PREFETCH)
        )
        try:
            for row, slot in enumerate(slots):
                if slot != current:
                    image, current = ahead.popleft().result(), slot
                    upcoming = next(distinct, None)
                    if upcoming is not None:
                        ahead.append(reader.submit(self._read, upcoming))
                assert image is not None
                if self.is_depth:
                    writer.add_codes(depth_codes(image, self.depth_max_m))
                else:
                    writer.add_bgr(image)
                if row in wanted:
                    chw = image[None] if self.is_depth else image[..., ::-1].transpose(2, 0, 1)
                    samples.append(stats.downsample(chw))
                tick()
            writer.close()
        except BaseException:
            writer.abort()
            raise
        finally:
            reader.shutdown(wait=True, cancel_futures=True)
        scale = 1.0 if self.is_depth else 255.0
        feature_stats = stats.image_stats(np.stack(samples), scale=scale)
        stream = probe(target)
        return {
            "info": {
                **stream.lerobot_info(),
                **self.settings.info,
                "video.pix_fmt": stream.pix_fmt,
            },
            "duration_s": stream.duration_s,
            "frames": writer.frames,
            "stats": feature_stats,
        }


def export_episode(
    episode: ProcessedEpisode,
    part_dir: Path,
    options: ExportOptions,
    export_key: str,
    *,
    keep_ranges: Sequence[tuple[int, int]] | None = None,
    progress: FrameProgress | None = None,
    verify: bool = True,
    min_psnr_db: float = DEFAULT_MIN_PSNR_DB,
) -> EpisodePart:
    """Write the episode's part at `part_dir` (a no-op when a complete one is there), of the
    frames in `keep_ranges` (`[start, stop)` frame numbers; None: every frame). `verify`
    (the default): check its frames against the processed episode before committing it
    (`verify_media.verify_part`; the verdict goes in part.json) and, when a check fails,
    leave no part and raise DatasetError naming it. `verify=False` (measuring the encoding
    alone) commits a part with no verdict, which a release's build then compares itself."""
    existing = load_part(part_dir)
    if existing is not None and existing.export_key == export_key:
        return existing
    fps = episode_fps(episode)
    grid = np.asarray(episode.lowdim[layout.GRID_KEY], np.int64)
    timeline = build_kept_timeline(grid, fps, keep_ranges)
    if timeline.length == 0:
        raise DatasetError(
            f"{episode.path}: the keep-ranges {list(keep_ranges or [])} keep no frame of its "
            f"{episode.frames}; review the episode again"
        )
    kept = len(np.unique(timeline.source)) if keep_ranges is not None else episode.frames
    rows_of = {
        c.name: _camera_rows(episode.capture_ns[c.name], timeline.source) for c in episode.cameras
    }
    table, values = _table(episode, timeline, fps, rows_of)
    streams = features.video_streams(episode, options)
    total, done = timeline.length * len(streams), [0]

    def tick() -> None:
        done[0] += 1
        if progress is not None and done[0] % 10 == 0:
            progress(done[0], total)

    with staged(part_dir) as staging:
        jobs = [
            _VideoJob(episode, key, camera, is_depth, rows_of[camera], options)
            for key, camera, is_depth in streams
        ]
        with ThreadPoolExecutor(max(1, len(jobs))) as pool:
            futures = {
                job.key: pool.submit(job.run, staging / VIDEOS_DIR / f"{job.key}.mp4", fps, tick)
                for job in jobs
            }
            # The rows and their stats while the encoders run, not before or after them.
            pq.write_table(table, staging / DATA_FILE, compression="snappy")
            feature_stats = {key: stats.column_stats(array) for key, array in values.items()}
            videos = {key: future.result() for key, future in futures.items()}
        feature_stats.update({key: video.pop("stats") for key, video in videos.items()})
        declared = features.episode_features(episode, options)
        for key, video in videos.items():
            declared[key]["info"] = video["info"]
        meta = {
            "export_key": export_key,
            "writer_version": WRITER_VERSION,
            "episode_id": episode.episode_id,
            "task": episode.instruction,
            "fps": fps,
            "length": timeline.length,
            "source_frames": kept,
            "keep_ranges": [list(r) for r in keep_ranges] if keep_ranges is not None else None,
            "filled_rows": int(values[features.FILLED].sum()),
            "max_time_error_ns": timeline.max_error_ns,
            "conversion_key": episode.metadata.get("conversion_key"),
            "cameras": [c.name for c in episode.cameras],
            "depth_max_m": {
                c.name: options.depth_max_for(c.name)
                for c in episode.cameras
                if c.has_depth and options.depth
            },
            "features": declared,
            "videos": videos,
            "stats": stats.to_json(feature_stats),
        }
        if verify:
            report, record = verify_part(staging, meta, episode.path, min_psnr_db=min_psnr_db)
            if not report.passed:
                raise DatasetError(
                    f"episode {episode.episode_id}: its export failed verification: "
                    f"{report.first_failure()}"
                )
            meta["verification"] = record
        (staging / PART_FILE).write_text(json.dumps(meta, indent=1))
        write_manifest(staging, export_key=export_key)
    if progress is not None:
        progress(total, total)
    part = load_part(part_dir)
    assert part is not None
    return part
