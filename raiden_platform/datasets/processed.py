"""A processed episode as the export reads it (`raiden_platform.conversion.layout`), after
checking every file against the episode's manifest: a file missing, changed or unlisted is a
DatasetError naming it, and nothing is exported from that episode."""

from __future__ import annotations

import json
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from raiden_platform.atomic_files import sha256_file
from raiden_platform.conversion import layout
from raiden_platform.episode import Manifest
from raiden_platform.errors import DatasetError

Int64Array = npt.NDArray[np.int64]


@dataclass(frozen=True)
class CameraInfo:
    name: str
    width: int
    height: int
    has_depth: bool
    #: cameras.json's `K` (3x3) and `extrinsics` entry (`{"calibrated": false, ...}` without
    #: a calibration; see docs/kinematics.md)
    K: tuple[tuple[float, ...], ...] | None = None
    extrinsics: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class ProcessedEpisode:
    path: Path
    metadata: dict[str, Any]
    cameras: list[CameraInfo]
    lowdim: dict[str, npt.NDArray[Any]]
    capture_ns: dict[str, Int64Array]  # per camera, -1 where a flagged slot has no frame

    @property
    def episode_id(self) -> str:
        return str(self.metadata["episode_id"])

    @property
    def frames(self) -> int:
        return len(self.lowdim[layout.GRID_KEY])

    @property
    def instruction(self) -> str:
        return str(self.metadata.get("instruction") or self.metadata.get("task", ""))

    @property
    def joint_names(self) -> list[str]:
        """`<follower>.joint_<n>` and `<follower>.gripper`, in the columns' order."""
        names = []
        for column in self.metadata.get("joint_columns", []):
            follower, _, index = str(column).rpartition(":")
            names.append(
                f"{follower}.gripper" if index == "6" else f"{follower}.joint_{int(index) + 1}"
            )
        return names

    def rgb_file(self, camera: str, slot: int) -> Path:
        return self.path / layout.RGB_DIR / camera / layout.frame_file(slot)

    def depth_file(self, camera: str, slot: int) -> Path:
        return self.path / layout.DEPTH_DIR / camera / layout.frame_file(slot)

    def base_from_camera(self, camera: CameraInfo, frames: Int64Array) -> npt.NDArray[Any] | None:
        """(len(frames), 4, 4) camera -> left arm base at those frames (a wrist camera's per
        frame file, a scene camera's static transform); None when it is not calibrated."""
        entry = camera.extrinsics
        if not entry.get("calibrated"):
            return None
        if entry.get("per_frame"):
            per_frame = np.load(self.path / str(entry["file"]), allow_pickle=False)
            return np.asarray(per_frame, np.float64)[frames]
        static = np.asarray(entry["T_base_from_camera"], np.float64).reshape(4, 4)
        return np.repeat(static[None], len(frames), axis=0)


def check_manifest(path: Path, *, threads: int = 4) -> Manifest:
    """Every file the manifest lists has its size and SHA-256; no file is missing."""
    manifest_path = path / layout.MANIFEST_FILE
    try:
        manifest = Manifest.model_validate_json(manifest_path.read_text())
    except FileNotFoundError:
        raise DatasetError(
            f"{path}: no {layout.MANIFEST_FILE}: not a complete processed "
            "episode (convert it again)"
        ) from None
    except ValueError as exc:
        what = exc.__class__.__name__
        raise DatasetError(f"{manifest_path}: unreadable manifest ({what})") from None

    def problem(entry: Any) -> str | None:
        file = path / entry.path
        try:
            if file.stat().st_size != entry.bytes:
                size = file.stat().st_size
                return f"{entry.path} has {size} bytes, the manifest says {entry.bytes}"
            if sha256_file(file) != entry.sha256:
                return f"{entry.path} does not match its SHA-256 in the manifest"
        except FileNotFoundError:
            return f"{entry.path} is missing"
        return None

    with ThreadPoolExecutor(threads) as pool:
        problems = [p for p in pool.map(problem, manifest.files) if p]
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise DatasetError(
            f"{path}: {problems[0]}{more}: the processed episode fails its manifest; "
            "reconvert it (`raiden process EPISODE --reconvert`)"
        )
    return manifest


def _camera(entry: dict[str, Any]) -> CameraInfo:
    K = entry.get("K")
    return CameraInfo(
        entry["name"],
        int(entry["width"]),
        int(entry["height"]),
        bool(entry["depth"]),
        None if K is None else tuple(tuple(float(v) for v in row) for row in K),
        dict(entry.get("extrinsics") or {}),
    )


def load_processed(path: Path, *, check: bool = True) -> ProcessedEpisode:
    """Read a processed episode (after `check_manifest` unless `check` is False)."""
    if check:
        check_manifest(path)
    try:
        metadata = json.loads((path / layout.METADATA_FILE).read_text())
        cameras_json = json.loads((path / layout.CAMERAS_FILE).read_text())["cameras"]
        with np.load(path / layout.LOWDIM_FILE, allow_pickle=False) as npz:
            lowdim = {key: npz[key] for key in npz.files}
        cameras = [_camera(c) for c in cameras_json]
        capture = {
            c.name: np.load(path / layout.TIMESTAMPS_DIR / f"{c.name}.npy").astype(np.int64)
            for c in cameras
        }
    except (OSError, KeyError, ValueError) as exc:
        raise DatasetError(f"{path}: not a readable processed episode ({exc})") from None
    for key in (layout.GRID_KEY, layout.JOINTS_KEY, layout.JOINTS_CMD_KEY):
        if key not in lowdim:
            raise DatasetError(f"{path / layout.LOWDIM_FILE}: no {key!r} array")
    return ProcessedEpisode(path, metadata, cameras, lowdim, capture)
