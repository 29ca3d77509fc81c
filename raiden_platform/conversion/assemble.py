"""Assembly: extracted cameras and robot data become one synchronised processed episode.

Every camera's timestamps are mapped onto the reference clock, the sync grid is built, the
frames each grid slot keeps are hard-linked from scratch to their final names (a frame used
for two slots is linked twice, never re-encoded), and the robot arrays are resampled onto
the grid. Writes into the staging directory only.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from raiden_platform.clocks import ClockFit, fit_clock, host_clock, to_reference
from raiden_platform.conversion import layout
from raiden_platform.conversion.align import align, robot_problems
from raiden_platform.conversion.extract import COLOR, DEPTH, ExtractedCamera
from raiden_platform.conversion.frames import Intrinsics
from raiden_platform.conversion.inputs import RawEpisode, RobotArrays, joint_keys
from raiden_platform.conversion.poses import episode_poses
from raiden_platform.conversion.sync import MissingPolicy, SyncResult, sync_cameras
from raiden_platform.episode import METADATA_FILE, Manifest, ManifestEntry
from raiden_platform.errors import EpisodeDataError
from raiden_platform.kinematics.poses import GRASP_SITE

Int64Array = npt.NDArray[np.int64]


@dataclass(frozen=True, slots=True)
class Assembled:
    frames: int
    sync: SyncResult
    metadata: dict[str, Any]


class _Files:
    """The output's manifest entries, collected as files are written or linked."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.entries: list[ManifestEntry] = []

    def write(self, relative: str, data: bytes) -> None:
        path = self.root / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
        self.add(relative, len(data), hashlib.sha256(data).hexdigest())

    def add(self, relative: str, size: int, sha256: str) -> None:
        self.entries.append(ManifestEntry(path=relative, bytes=size, sha256=sha256))


def _clock(raw: RawEpisode, camera: str, extracted: ExtractedCamera) -> ClockFit:
    if extracted.info["clock"] == "host":
        return host_clock()
    samples = raw.metadata.clock_offset_samples.get(camera)
    if not samples:
        metadata_path = (raw.files_dir or raw.raw_dir) / METADATA_FILE
        raise EpisodeDataError(
            f"{metadata_path}: no clock offset samples for "
            f"camera {camera!r}, whose timestamps are on its own clock",
            path=str(metadata_path),
        )
    return fit_clock([(int(h), int(c)) for h, c in samples])


def _on_reference(
    raw: RawEpisode, extracted: dict[str, ExtractedCamera]
) -> tuple[dict[str, Int64Array], dict[str, ClockFit]]:
    fits = {name: _clock(raw, name, cam) for name, cam in extracted.items()}
    # An imported episode's robot data is on host time (upstream's), so its timeline is too.
    reference = host_clock() if raw.robot_on_host else fits[raw.reference]
    times = {}
    for name, cam in extracted.items():
        source = cam.source_timestamps()
        on_reference = name == raw.reference and not raw.robot_on_host
        times[name] = source if on_reference else to_reference(source, fits[name], reference)
    return times, fits


def _sync(
    raw: RawEpisode,
    robot: RobotArrays,
    times: dict[str, Int64Array],
    period_ns: int,
    policy: MissingPolicy,
    max_gap_ns: int,
) -> SyncResult:
    robot_path = raw.robot_file
    robot_times = np.asarray(robot["timestamps"], dtype=np.int64)
    for name, camera_times in times.items():
        if np.any(np.diff(camera_times) <= 0):
            at = int(np.argmax(np.diff(camera_times) <= 0)) + 1
            raise EpisodeDataError(
                f"{raw.camera_files[name]}: frame timestamps go backwards at frame {at}",
                path=str(raw.camera_files[name]),
            )
        if len(camera_times) < 2:
            raise EpisodeDataError(
                f"{raw.camera_files[name]}: {len(camera_times)} frame(s); "
                "conversion needs two or more",
                path=str(raw.camera_files[name]),
            )
    result = sync_cameras(
        times, raw.reference, period_ns, (int(robot_times[0]), int(robot_times[-1])), policy
    )
    if len(result.grid_ns) == 0:
        raise EpisodeDataError(
            f"{raw.raw_dir}: no time at which every camera and the robot data all have data",
            path=str(raw.raw_dir),
        )
    problems = robot_problems(robot_times, result.window_ns, max_gap_ns)
    if problems:
        raise EpisodeDataError(f"{robot_path}: {'; '.join(problems)}", path=str(robot_path))
    return result


def _link_frames(files: _Files, cam: ExtractedCamera, index: Int64Array) -> None:
    scratch = Path(cam.scratch_dir)
    hashes = cam.file_index()
    for kind, final_dir in ((COLOR, layout.RGB_DIR), (DEPTH, layout.DEPTH_DIR)):
        if not hashes[kind]:
            continue
        target = files.root / final_dir / cam.camera
        target.mkdir(parents=True, exist_ok=True)
        for slot, source in enumerate(index.tolist()):
            if source < 0:
                continue  # a flagged missing slot: no file
            name = layout.frame_file(slot)
            os.link(scratch / kind / layout.frame_file(source), target / name)
            size, sha256 = hashes[kind][source]
            files.add(f"{final_dir}/{cam.camera}/{name}", size, sha256)


def _npy(array: npt.NDArray[Any]) -> bytes:
    import io

    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=False)
    return buffer.getvalue()


def _npz(arrays: dict[str, npt.NDArray[Any]]) -> bytes:
    import io

    buffer = io.BytesIO()
    np.savez(buffer, allow_pickle=False, **arrays)
    return buffer.getvalue()


def _lowdim(
    raw: RawEpisode,
    resampled: dict[str, npt.NDArray[np.float64]],
    sync: SyncResult,
    numbers: dict[str, Int64Array],
) -> dict[str, npt.NDArray[Any]]:
    measured = [resampled[joint_keys(f)[0]] for f in raw.followers]
    commanded = [resampled[joint_keys(f)[1]] for f in raw.followers]
    arrays: dict[str, npt.NDArray[Any]] = {
        layout.GRID_KEY: sync.grid_ns,
        layout.JOINTS_KEY: np.concatenate(measured, axis=1),
        layout.JOINTS_CMD_KEY: np.concatenate(commanded, axis=1),
    }
    arrays.update(resampled)
    for name, index in sync.frame_index.items():
        arrays[layout.SYNC_ERROR_PREFIX + name] = sync.error_ns[name]
        arrays[layout.FRAME_INDEX_PREFIX + name] = np.where(index >= 0, numbers[name][index], -1)
    return arrays


def _source_gaps(index: Int64Array, numbers: Int64Array) -> int:
    """Frames the camera itself dropped inside the output window: gaps in its counter."""
    used = index[index >= 0]
    if len(used) == 0:
        return 0
    inside = numbers[int(used.min()) : int(used.max()) + 1]
    return int(np.sum(np.diff(inside) - 1))


def _camera_entry(raw: RawEpisode, cam: ExtractedCamera) -> dict[str, Any]:
    config = raw.camera_configs.get(cam.camera, {})
    color = Intrinsics(**{**cam.info["color"], "coeffs": tuple(cam.info["color"]["coeffs"])})
    if cam.rotation_deg == 180:
        color = color.rotated_180()
    return {
        "name": cam.camera,
        "role": config.get("role", ""),
        "type": config.get("type", ""),
        "serial": cam.info["serial"] or config.get("serial", ""),
        "model": cam.info["model"],
        "fps": cam.info["fps"],
        "rotation_deg": cam.rotation_deg,
        **color.to_json(),
        "depth": cam.info["has_depth"],
        "depth_units": "mm" if cam.info["has_depth"] else None,
        "reference_clock": cam.camera == raw.reference,
    }


def assemble(
    raw: RawEpisode,
    robot: RobotArrays,
    extracted: dict[str, ExtractedCamera],
    staging: Path,
    *,
    parameters: dict[str, Any],
    conversion_key: str,
    converter_version: str,
    policy: MissingPolicy,
    max_gap_ns: int,
) -> Assembled:
    missing = [c for c in raw.camera_files if c not in extracted]
    if missing:
        raise ValueError(f"cameras {missing} were not extracted")
    times, fits = _on_reference(raw, extracted)
    period_ns = round(1e9 / float(extracted[raw.reference].info["fps"]))
    sync = _sync(raw, robot, times, period_ns, policy, max_gap_ns)
    files = _Files(staging)
    numbers = {name: cam.frame_numbers() for name, cam in extracted.items()}
    frame_times = {}
    for name, cam in extracted.items():
        index = sync.frame_index[name]
        _link_frames(files, cam, index)
        used = np.where(index >= 0, times[name][np.maximum(index, 0)], -1).astype(np.int64)
        files.write(f"{layout.TIMESTAMPS_DIR}/{name}.npy", _npy(used))
        frame_times[name] = used
    resampled = align(robot, sync.grid_ns)
    rotations = {name: cam.rotation_deg for name, cam in extracted.items()}
    poses = episode_poses(raw, robot, resampled, sync.grid_ns, frame_times, rotations)
    files.write(layout.LOWDIM_FILE, _npz(_lowdim(raw, resampled, sync, numbers) | poses.lowdim))
    for name, extrinsics in poses.per_frame.items():
        files.write(f"{layout.EXTRINSICS_DIR}/{name}.npy", _npy(extrinsics))
    cameras = [_camera_entry(raw, extracted[name]) | {"extrinsics": poses.cameras[name]}
               for name in raw.camera_files]  # fmt: skip
    files.write(
        layout.CAMERAS_FILE,
        json.dumps({"cameras": cameras, "calibration": poses.summary}, indent=1).encode(),
    )
    meta = raw.metadata
    metadata = {
        "episode_id": str(meta.episode_id),
        "task": meta.task_name,
        "instruction": meta.task_instruction,
        "episode_index": meta.episode_index,
        "rig": meta.rig,
        "teacher": meta.teacher,
        "verdict": meta.verdict,
        "source_manifest_sha256": raw.manifest_sha256,
        "conversion_key": conversion_key,
        "converter_version": converter_version,
        "parameters": parameters,
        "frame_count": len(sync.grid_ns),
        "reference_camera": raw.reference,
        "cameras": list(raw.camera_files),
        "period_ns": period_ns,
        "sync": {
            "cameras": {n: s.to_json() for n, s in sync.cameras.items()},
            "dropped_slots": sync.dropped_slots,
            "trimmed_slots": sync.trimmed_slots,
            "window_ns": list(sync.window_ns),
            "policy": sync.policy.value,
        },
        "clocks": {n: fit.describe() for n, fit in fits.items()},
        "frames_without_depth": {n: c.frames_without_depth for n, c in extracted.items()},
        "source_gaps": {n: _source_gaps(sync.frame_index[n], numbers[n]) for n in extracted},
        "joint_limits": {f.name: {"lower": f.lower, "upper": f.upper} for f in raw.followers},
        "joint_columns": [f"{f.name}:{i}" for f in raw.followers for i in range(7)],
        "kinematics": {
            f.name: {"side": f.side, "model": f.model, "site": GRASP_SITE} for f in raw.followers
        },
        "calibration": poses.summary,
        "converted_at": datetime.now(UTC).isoformat(),
    }
    files.write(layout.METADATA_FILE, json.dumps(metadata, indent=1).encode())
    manifest = Manifest(
        episode_id=meta.episode_id, complete=True, created_at=datetime.now(UTC), files=files.entries
    )
    (staging / layout.MANIFEST_FILE).write_text(manifest.model_dump_json(indent=1))
    return Assembled(frames=len(sync.grid_ns), sync=sync, metadata=metadata)
