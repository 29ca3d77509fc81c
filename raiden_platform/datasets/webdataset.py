"""WebDataset shards in the shape of upstream's `rd shardify` (upstream study §8.1), seeded and
reproducible: the same episodes and options give byte-identical tars.

A sample is one anchor frame of one episode with a window of T = past + 1 + future lowdim
steps, `stride` frames apart, indices clamped to the episode (copy padding); a sample is
dropped when it would need more padding than `max_padding_left`/`max_padding_right` steps.
With keep-ranges from review, each range is windowed on its own (anchors and clamping
inside it), so no window spans a cut. Samples are shuffled with `seed` (no uuid4, no unseeded
shuffle) and written
`samples_per_shard` to a plain tar (`shard-000000.tar`, ...), as the `webdataset` package
reads them: members `<key>.<field>`, where `<key>` has no dot, grouped by key.

    <key>.<camera>_t<k>.jpg        RGB of the frame at anchor + k, k in `image_offsets`
                                   (resized to `resize` with Lanczos when set)
    <key>.<camera>_t<k>.depth.png  with `depth_png`: the processed 16-bit mm depth PNG
    <key>.lowdim.npz               upstream's keys per follower side (`shard_lowdim`):
                                   joints measured and commanded (T,7), end-effector
                                   poses measured and commanded (xyz, rot_6d, gripper,
                                   and relative to the anchor's measured pose); past_mask,
                                   future_mask (T,); capture_time_ns.<camera> (T,);
                                   intrinsics.<camera> (len(image_offsets), 3, 3) and,
                                   calibrated only, extrinsics.<camera> (..., 4, 4)
    <key>.metadata.json            episode, anchor, window, padding, cameras, length
    <key>.language_instructions.json   {"original": [instruction]}

Beside the shards: manifest.jsonl ({"shard", "num_sequences"} per line, as upstream),
stats.json (per float lowdim key: upstream's global and per-step mean, std, min, max and
its percentiles, `shard_stats`, over every `stats_stride`-th sample), and
processing_metadata.json (the options and counts); manifest.json is written last.
"""

from __future__ import annotations

import io
import json
import random
import tarfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from raiden_platform.datasets import SHARD_WRITER_VERSION
from raiden_platform.datasets.options import ExportOptions
from raiden_platform.datasets.parts import staged, write_manifest
from raiden_platform.datasets.processed import CameraInfo, ProcessedEpisode
from raiden_platform.datasets.shard_lowdim import future_motion_m, window_arrays
from raiden_platform.datasets.shard_stats import LowdimStats
from raiden_platform.errors import DatasetError

SHARD = "shard-{index:06d}.tar"


@dataclass(frozen=True)
class Sample:
    episode: int  # position in the episode list
    anchor: int
    start: int = 0  # the frames [start, stop) the window stays inside (a keep-range)
    stop: int | None = None  # None: the episode's end


@dataclass(frozen=True)
class ShardSet:
    path: Path
    shards: int
    samples: int
    size_bytes: int


def window(
    anchor: int, length: int, options: ExportOptions
) -> tuple[npt.NDArray[np.int64], int, int]:
    """(clamped frame indices, left padding, right padding) of the window around `anchor`."""
    steps = np.arange(-options.past_steps, options.future_steps + 1) * options.stride + anchor
    left = int(np.sum(steps < 0))
    right = int(np.sum(steps >= length))
    return np.clip(steps, 0, length - 1), left, right


def _fits(anchor: int, length: int, options: ExportOptions) -> bool:
    _, left, right = window(anchor, length, options)
    return left <= options.max_padding_left and right <= options.max_padding_right


def plan_samples(
    lengths: list[int],
    options: ExportOptions,
    keep: Sequence[Sequence[tuple[int, int]] | None] | None = None,
) -> list[Sample]:
    """Every anchor whose window fits the padding limits, shuffled with the seed; `keep`
    (per episode, its keep-ranges or None) restricts anchors and windows to those ranges."""
    samples = []
    for e, n in enumerate(lengths):
        ranges = keep[e] if keep is not None else None
        if ranges is None:
            samples += [Sample(e, a) for a in range(n) if _fits(a, n, options)]
            continue
        for start, stop in ranges:
            stop = min(stop, n)
            samples += [
                Sample(e, a, start, stop)
                for a in range(start, stop)
                if _fits(a - start, stop - start, options)
            ]
    random.Random(options.seed).shuffle(samples)
    return samples


def sample_steps(sample: Sample, frames: int, options: ExportOptions) -> tuple[Any, int, int]:
    """(frame numbers, left padding, right padding) of a sample's window in its episode."""
    stop = frames if sample.stop is None else sample.stop
    steps, left, right = window(sample.anchor - sample.start, stop - sample.start, options)
    return steps + sample.start, left, right


def _still(episode: ProcessedEpisode, sample: Sample, options: ExportOptions) -> bool:
    """Whether both arms stay within `still_threshold_m` over the sample's future steps."""
    steps, _, _ = sample_steps(sample, episode.frames, options)
    motion = future_motion_m(episode, sample.anchor, steps[options.past_steps + 1 :])
    if motion is None:
        raise DatasetError(
            f"{episode.path}: filtering still samples needs the end-effector poses "
            "(converter 1.3, kinematics); reconvert the episode or drop still_threshold_m"
        )
    assert options.still_threshold_m is not None
    return motion < options.still_threshold_m


def _member(tar: tarfile.TarFile, name: str, data: bytes) -> None:
    info = tarfile.TarInfo(name)
    info.size, info.mtime, info.mode, info.uid, info.gid = len(data), 0, 0o644, 0, 0
    tar.addfile(info, io.BytesIO(data))


def _jpeg(
    path: Path, quality: int, size: tuple[int, int] | None = None
) -> tuple[bytes, tuple[int, int]]:
    """The JPEG of the PNG at `path` (resized to `size`, (H, W), when set) and the (H, W)
    of the PNG as stored, which the intrinsics are rescaled from."""
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise DatasetError(f"{path}: missing or not a readable PNG")
    stored = (int(image.shape[0]), int(image.shape[1]))
    if size is not None and stored != size:
        image = cv2.resize(image, (size[1], size[0]), interpolation=cv2.INTER_LANCZOS4)
    ok, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    return bytes(data.tobytes()), stored


def _depth_png(path: Path) -> bytes:
    """The processed depth PNG as it is (16-bit millimetres, full resolution, as upstream)."""
    try:
        return path.read_bytes()
    except OSError:
        raise DatasetError(f"{path}: missing depth PNG") from None


def _resized_K(
    K: npt.NDArray[np.float32], stored: tuple[int, int], size: tuple[int, int] | None
) -> npt.NDArray[np.float32]:
    """K of an image stored at `stored` (H, W) once resized to `size` (None: as stored)."""
    if size is None or size == stored:
        return K
    # cv2.resize maps pixel centres: x' = (x + 0.5) * W/w - 0.5, y' likewise.
    sx, sy = size[1] / stored[1], size[0] / stored[0]
    out = np.diag([sx, sy, 1.0]).astype(np.float32) @ K
    out[0, 2] += 0.5 * (sx - 1.0)
    out[1, 2] += 0.5 * (sy - 1.0)
    return out


def _camera_arrays(
    episode: ProcessedEpisode,
    camera: CameraInfo,
    frames: npt.NDArray[np.int64],
    stored: list[tuple[int, int]],
    size: tuple[int, int] | None = None,
) -> dict[str, npt.NDArray[np.float32]]:
    """`intrinsics.<camera>` (len(frames), 3, 3), the K of each image as the shard stores it
    (rescaled to `size`, (H, W), from the shape its PNG has, `stored`, when the JPEGs are
    resized), and, when the camera is calibrated, `extrinsics.<camera>` (len(frames), 4, 4)
    camera -> left arm base at those frames; an uncalibrated camera has no extrinsics key
    (never an identity)."""
    out = {}
    if camera.K is not None:
        K = np.asarray(camera.K, np.float32)
        out[f"intrinsics.{camera.name}"] = np.stack([_resized_K(K, hw, size) for hw in stored])
    extrinsics = episode.base_from_camera(camera, frames)
    if extrinsics is not None:
        out[f"extrinsics.{camera.name}"] = extrinsics.astype(np.float32)
    return out


def _sample(
    episode: ProcessedEpisode, sample: Sample, options: ExportOptions, stats: LowdimStats | None
) -> dict[str, bytes]:
    """The members of one sample; its lowdim feeds `stats` (None: a sample stats_stride
    leaves out)."""
    n = episode.frames
    steps, left, right = sample_steps(sample, n, options)
    last = (n if sample.stop is None else sample.stop) - 1
    key = f"{episode.episode_id[:8]}_{sample.anchor:06d}"
    past = np.arange(-options.past_steps, options.future_steps + 1) < 0
    valid = steps == (
        np.arange(-options.past_steps, options.future_steps + 1) * options.stride + sample.anchor
    )
    arrays: dict[str, Any] = {
        **window_arrays(episode, steps, options.past_steps),
        "past_mask": past & valid,
        "future_mask": ~past & valid,
    }
    for camera in episode.cameras:
        arrays[f"capture_time_ns.{camera.name}"] = episode.capture_ns[camera.name][steps]
    if stats is not None:
        stats.add(arrays)
    frames = np.array(
        [min(max(sample.anchor + k, sample.start), last) for k in options.image_offsets], np.int64
    )
    images: dict[str, bytes] = {}
    for camera in episode.cameras:
        stored = []
        for offset, frame in zip(options.image_offsets, frames, strict=True):
            images[f"{key}.{camera.name}_t{offset}.jpg"], shape = _jpeg(
                episode.rgb_file(camera.name, int(frame)), options.jpeg_quality, options.resize
            )
            stored.append(shape)
            if options.depth_png and camera.has_depth:
                images[f"{key}.{camera.name}_t{offset}.depth.png"] = _depth_png(
                    episode.depth_file(camera.name, int(frame))
                )
        arrays.update(_camera_arrays(episode, camera, frames, stored, options.resize))
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    out = {f"{key}.lowdim.npz": buffer.getvalue(), **images}
    metadata = {
        "episode_id": episode.episode_id,
        "sample_id": key,
        "anchor_timestep": sample.anchor,
        "lowdim_start_timestep": int(steps[0]),
        "lowdim_end_timestep": int(steps[-1]),
        "past_padding": left,
        "future_padding": right,
        "camera_names": [c.name for c in episode.cameras],
        "original_episode_length": n,
        "is_padded": bool(left or right),
        "stride": options.stride,
    }
    if sample.stop is not None:  # trimmed by review: the keep-range the window stays in
        metadata["keep_range"] = [sample.start, sample.stop]
    out[f"{key}.metadata.json"] = json.dumps(metadata, sort_keys=True).encode()
    out[f"{key}.language_instructions.json"] = json.dumps(
        {"original": [episode.instruction]}
    ).encode()
    return out


def write_shards(
    episodes: list[ProcessedEpisode],
    target: Path,
    options: ExportOptions,
    info: dict[str, Any],
    keep: Sequence[Sequence[tuple[int, int]] | None] | None = None,
) -> ShardSet:
    """The shard set of `episodes`, of the frames `keep` (per episode) keeps."""
    samples = plan_samples([e.frames for e in episodes], options, keep)
    planned = len(samples)
    if options.still_threshold_m is not None:
        samples = [s for s in samples if not _still(episodes[s.episode], s, options)]
    if not samples and planned:
        raise DatasetError(
            f"every one of the {planned} samples is still (both arms within "
            f"{options.still_threshold_m} m over the future steps); lower still_threshold_m"
        )
    if not samples:
        raise DatasetError(
            "no sample fits the window and padding limits; lower "
            "future_steps/stride or raise max_padding_right"
        )
    stats = LowdimStats(options.seed)
    with staged(target) as staging:
        lines = []
        for index, start in enumerate(range(0, len(samples), options.samples_per_shard)):
            chunk = samples[start : start + options.samples_per_shard]
            name = SHARD.format(index=index)
            with tarfile.open(staging / name, "w", format=tarfile.USTAR_FORMAT) as tar:
                for position, sample in enumerate(chunk, start):
                    counted = stats if position % options.stats_stride == 0 else None
                    for member, data in _sample(
                        episodes[sample.episode], sample, options, counted
                    ).items():
                        _member(tar, member, data)
            lines.append(
                json.dumps({"shard": name.removesuffix(".tar"), "num_sequences": len(chunk)})
            )
        (staging / "manifest.jsonl").write_text("\n".join(lines) + "\n")
        (staging / "stats.json").write_text(json.dumps(stats.result()))
        meta = {
            **info,
            "writer_version": SHARD_WRITER_VERSION,
            "options": options.parameters(),
            "samples": len(samples),
            "shards": len(lines),
            "episodes": [e.episode_id for e in episodes],
        }
        if options.still_threshold_m is not None:
            meta["still_samples_dropped"] = planned - len(samples)
        (staging / "processing_metadata.json").write_text(json.dumps(meta, indent=1))
        manifest = write_manifest(
            staging, **{k: info[k] for k in ("dataset", "version") if k in info}
        )
    size = sum(int(f["bytes"]) for f in manifest["files"])
    return ShardSet(target, len(lines), len(samples), size)


def read_shard_samples(path: Path) -> dict[str, dict[str, bytes]]:
    """The samples of one shard by key, as the webdataset package groups members."""
    samples: dict[str, dict[str, bytes]] = {}
    with tarfile.open(path) as tar:
        for member in tar.getmembers():
            key, _, field = member.name.partition(".")
            handle = tar.extractfile(member)
            assert handle is not None
            samples.setdefault(key, {})[field] = handle.read()
    return samples


def verify_shards(root: Path) -> list[str]:
    """Problems with a shard set: every shard listed in manifest.jsonl is a readable tar with
    that many samples, each with its lowdim, metadata and images."""
    problems = []
    listed = [
        json.loads(line)
        for line in (root / "manifest.jsonl").read_text().splitlines()
        if line.strip()
    ]
    for entry in listed:
        path = root / f"{entry['shard']}.tar"
        try:
            samples = read_shard_samples(path)
        except (OSError, tarfile.TarError) as exc:
            problems.append(f"{path.name}: unreadable ({exc})")
            continue
        if len(samples) != entry["num_sequences"]:
            problems.append(
                f"{path.name}: {len(samples)} samples, manifest.jsonl says {entry['num_sequences']}"
            )
        for key, fields in samples.items():
            if not {"lowdim.npz", "metadata.json"} <= set(fields) or not any(
                f.endswith(".jpg") for f in fields
            ):
                problems.append(f"{path.name}: sample {key} lacks fields ({sorted(fields)})")
                break
    return problems
