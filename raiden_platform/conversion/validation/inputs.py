"""The files validation reads, loaded once and tolerantly: a missing or corrupt input is kept as
a reason, and only the checks that need it fail (with `InputError`, naming the file).

What is expected on disk (see `conversion.layout` and `episode`):

    processed/metadata.json   {"cameras": [names], "reference_camera", "frame_count",
                              "period_ns", "source_manifest_sha256",
                              "sync": {"cameras": {name: CameraSync.to_json()},
                                       "dropped_slots", "trimmed_slots", "window_ns"},
                              "joint_limits": {arm: {"lower": [...], "upper": [...]}}?, ...}
    processed/lowdim.npz      timestamps, joints, joints_cmd, sync_error_ns_<camera>,
                              source_frame_<camera>, <arm>_joint_pos, ... (no pickles)
    processed/timestamps/<camera>.npy, rgb/<camera>/*.png, depth/<camera>/*.png
    raw/robot_data.npz        timestamps (int64 ns, reference clock) + robot keys
    raw/cameras/<camera>.{svo2,db3,bag}, and manifest.json in both directories
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from raiden_platform.conversion import layout
from raiden_platform.episode import CAMERAS_DIR, ROBOT_DATA_FILE, ManifestEntry
from raiden_platform.upstream_episode import raw_files_dir

CONTAINER_SUFFIXES = (".svo2", ".db3", ".bag")
Arrays = dict[str, npt.NDArray[Any]]


class InputError(Exception):
    """A check's input is missing or unreadable; the check fails as an `error`. Internal to
    validation: `validate_episode` turns it into a result and never lets it out."""

    def __init__(self, path: Path, problem: str) -> None:
        self.path = path
        super().__init__(f"{path}: {problem}")


@dataclass(frozen=True, slots=True)
class Loaded:
    """A value read from `path`, or why it could not be."""

    path: Path
    value: Any = None
    problem: str | None = None

    def get(self) -> Any:
        if self.problem is not None:
            raise InputError(self.path, self.problem)
        return self.value


def load_json(path: Path) -> Loaded:
    try:
        value = json.loads(path.read_text())
    except FileNotFoundError:
        return Loaded(path, problem="missing")
    except (OSError, ValueError) as exc:  # ValueError covers bad JSON and bad UTF-8
        return Loaded(path, problem=f"unreadable JSON ({exc})")
    if not isinstance(value, dict):
        return Loaded(path, problem="not a JSON object")
    return Loaded(path, value)


def load_npz(path: Path) -> Loaded:
    try:  # our own handle: np.load(path) leaks its file when the zip is corrupt
        with path.open("rb") as handle, np.load(handle, allow_pickle=False) as archive:
            return Loaded(path, {key: archive[key] for key in archive.files})
    except FileNotFoundError:
        return Loaded(path, problem="missing")
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        return Loaded(path, problem=f"unreadable npz ({exc})")


def load_npy(path: Path) -> Loaded:
    try:
        with path.open("rb") as handle:
            return Loaded(path, np.load(handle, allow_pickle=False))
    except FileNotFoundError:
        return Loaded(path, problem="missing")
    except (OSError, ValueError, EOFError) as exc:
        return Loaded(path, problem=f"unreadable npy ({exc})")


def load_manifest_entries(path: Path) -> Loaded:
    """The `files` of a manifest (raw or processed: only that part is shared), plus its other
    top-level fields as `value[1]`."""
    loaded = load_json(path)
    if loaded.problem is not None:
        return loaded
    files = loaded.value.get("files")
    if not isinstance(files, list):
        return Loaded(path, problem="no 'files' list")
    try:
        entries = [ManifestEntry.model_validate(item) for item in files]
    except ValueError as exc:  # pydantic's ValidationError is a ValueError
        return Loaded(path, problem=f"malformed file entry ({exc.__class__.__name__})")
    return Loaded(path, (entries, loaded.value))


def lookup(loaded: Loaded, *keys: str) -> Any:
    """`loaded.value[k0][k1]...`, or an `InputError` naming the file and the dotted key."""
    value = loaded.get()
    for depth, key in enumerate(keys):
        if not isinstance(value, Mapping) or key not in value:
            raise InputError(loaded.path, f"no {'.'.join(keys[: depth + 1])!r}")
        value = value[key]
    return value


def as_number(loaded: Loaded, *keys: str) -> float:
    value = lookup(loaded, *keys)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputError(loaded.path, f"{'.'.join(keys)!r} is not a number: {value!r}")
    return float(value)


def numeric(path: Path, key: str, array: npt.NDArray[Any]) -> npt.NDArray[Any]:
    if array.dtype.kind not in "biuf" or array.ndim == 0:
        raise InputError(path, f"{key!r} is not a numeric array ({array.dtype}, {array.shape})")
    return array


@dataclass(slots=True)
class EpisodeInputs:
    """Every file validation reads, each loaded at most once."""

    raw_dir: Path
    processed_dir: Path
    #: Where the raw files are: raw_dir, or an imported episode's upstream directory.
    files_dir: Path = field(init=False)
    metadata: Loaded = field(init=False)
    lowdim: Loaded = field(init=False)
    robot: Loaded = field(init=False)
    _timestamps: dict[str, Loaded] = field(init=False, default_factory=dict)

    def __post_init__(self) -> None:
        self.files_dir = raw_files_dir(self.raw_dir)
        self.metadata = load_json(self.processed_dir / layout.METADATA_FILE)
        self.lowdim = load_npz(self.processed_dir / layout.LOWDIM_FILE)
        self.robot = load_npz(self.files_dir / ROBOT_DATA_FILE)

    @property
    def cameras(self) -> list[str]:
        """The processed cameras: metadata.json's list, else what is on disk."""
        if self.metadata.problem is None:
            names = self.metadata.value.get("cameras")
            if isinstance(names, list) and names and all(isinstance(n, str) for n in names):
                return names
        for directory in (layout.TIMESTAMPS_DIR, layout.RGB_DIR):
            found = sorted(p.stem if p.is_file() else p.name
                           for p in (self.processed_dir / directory).glob("*"))  # fmt: skip
            if found:
                return found
        raise InputError(self.metadata.path, "no camera list, and no timestamps/ or rgb/ dirs")

    def lowdim_arrays(self) -> Arrays:
        arrays: Arrays = self.lowdim.get()
        return arrays

    def lowdim_array(self, key: str) -> npt.NDArray[Any]:
        """A numeric array of lowdim.npz (anything else is an input error, not a crash)."""
        arrays = self.lowdim_arrays()
        if key not in arrays:
            raise InputError(self.lowdim.path, f"no {key!r} array")
        return numeric(self.lowdim.path, key, arrays[key])

    def grid_ns(self) -> npt.NDArray[np.int64]:
        grid = self.lowdim_array(layout.GRID_KEY)
        if grid.ndim != 1 or len(grid) < 2:
            raise InputError(self.lowdim.path, f"{layout.GRID_KEY!r} has shape {grid.shape}; "
                             "need at least 2 grid times")  # fmt: skip
        return grid.astype(np.int64)

    def robot_timestamps(self) -> npt.NDArray[np.int64]:
        arrays: Arrays = self.robot.get()
        if "timestamps" not in arrays:
            raise InputError(self.robot.path, "no 'timestamps' array")
        times = numeric(self.robot.path, "timestamps", arrays["timestamps"])
        if times.ndim != 1:
            raise InputError(self.robot.path, f"'timestamps' has shape {times.shape}")
        return times.astype(np.int64)

    def camera_timestamps(self, camera: str) -> npt.NDArray[Any]:
        if camera not in self._timestamps:
            path = self.processed_dir / layout.TIMESTAMPS_DIR / f"{camera}.npy"
            self._timestamps[camera] = load_npy(path)
        loaded = self._timestamps[camera]
        return numeric(loaded.path, "timestamps", loaded.get())

    def frame_files(self, kind: str, camera: str) -> list[Path]:
        """The PNGs of rgb/<camera> or depth/<camera>, in frame order."""
        return sorted((self.processed_dir / kind / camera).glob("*.png"))

    def containers(self) -> list[Path]:
        directory = self.files_dir / CAMERAS_DIR
        return sorted(p for p in directory.glob("*") if p.suffix in CONTAINER_SUFFIXES)
