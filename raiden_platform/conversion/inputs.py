"""Loading a raw episode's inputs for conversion, each failure one clear line naming the file.

Everything is checked before any frame is decoded, so a bad episode fails in milliseconds
and leaves nothing behind: the metadata, the manifest (present and complete), each camera
file (present, size as the manifest says), and the robot data (readable, with timestamps and
the follower arrays the joints are made of).

An episode imported from the upstream toolkit is read through `upstream_episode`: its import
record says where its files are, its manifest was taken at import, and its metadata is
adapted into `RawMetadata`. Robot arrays are keyed by arm name in memory (`follower_left_...`)
whatever the file's version named them (see `episode`), so the output is the same.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from pydantic import ValidationError

from raiden_platform.episode import (
    CAMERAS_DIR,
    IMPORT_RECORD_FILE,
    MANIFEST_FILE,
    METADATA_FILE,
    ROBOT_DATA_FILE,
    Manifest,
    RawMetadata,
)
from raiden_platform.errors import EpisodeDataError
from raiden_platform.kinematics.model_files import DEFAULT_MODEL, MODEL_NAMES
from raiden_platform.upstream_episode import (
    ImportRecord,
    camera_order,
    parse_upstream_metadata,
    read_import_record,
    to_raw_metadata,
)

RobotArrays = dict[str, npt.NDArray[np.generic]]
GRIPPER_CLOSED, GRIPPER_OPEN = 0.0, 1.0


def _bad(path: Path, message: str) -> EpisodeDataError:
    return EpisodeDataError(f"{path}: {message}", path=str(path))


@dataclass(frozen=True, slots=True)
class Follower:
    """A follower arm as conversion needs it: which columns it fills in `joints`."""

    name: str
    side: str
    lower: list[float]  # 7 values: six joints, then the gripper
    upper: list[float]
    #: The arm's MuJoCo model (raiden_platform.kinematics); older episodes: upstream's.
    model: str = DEFAULT_MODEL


@dataclass(frozen=True, slots=True)
class RawEpisode:
    raw_dir: Path
    metadata: RawMetadata
    manifest_sha256: str  # of manifest.json's bytes: the identity of this raw content
    camera_files: dict[str, Path]  # reference camera first
    camera_configs: dict[str, dict[str, Any]]
    followers: list[Follower]  # left before right
    #: Where robot_data.npz and cameras/ are: raw_dir, or an imported episode's source.
    files_dir: Path | None = None
    #: An imported episode's cameras in upstream's converter order, when upstream's rule is to
    #: pick the reference camera from the decoded timestamps (`with_reference`); else empty.
    reference_candidates: tuple[str, ...] = ()
    #: Robot timestamps on host time (upstream's), not on the reference camera's clock.
    robot_on_host: bool = False

    @property
    def reference(self) -> str:
        return self.metadata.reference_camera

    @property
    def robot_file(self) -> Path:
        return (self.files_dir or self.raw_dir) / ROBOT_DATA_FILE

    def with_reference(self, camera: str) -> RawEpisode:
        """The same episode with `camera` as its reference (and first in camera_files)."""
        metadata = self.metadata.model_copy(update={"reference_camera": camera})
        order = [camera] + [c for c in self.camera_files if c != camera]
        return dataclasses.replace(
            self, metadata=metadata, camera_files={c: self.camera_files[c] for c in order},
            camera_configs={c: self.camera_configs[c] for c in order}, reference_candidates=(),
        )  # fmt: skip


def _read_json(path: Path) -> Any:
    if not path.is_file():
        raise _bad(path, "missing")
    try:
        return json.loads(path.read_bytes())
    except (OSError, ValueError) as exc:
        raise _bad(path, f"not valid JSON ({exc})") from exc


def _first_error(exc: ValidationError) -> str:
    error = exc.errors()[0]
    where = ".".join(str(p) for p in error["loc"]) or "(top level)"
    return f"field {where}: {error['msg']}"


def _followers(metadata: RawMetadata, path: Path) -> list[Follower]:
    arms = metadata.rig_config.get("arms", [])
    found = []
    for arm in arms:
        if arm.get("role") != "follower":
            continue
        try:
            # The 7th column is the gripper as observed: 0 closed .. 1 open (YamArm).
            lower = [*arm["joint_lower_rad"], GRIPPER_CLOSED]
            upper = [*arm["joint_upper_rad"], GRIPPER_OPEN]
            model = str(arm.get("model", DEFAULT_MODEL))
            if model not in MODEL_NAMES:
                raise _bad(path, f"rig_config arm {arm['name']!r}: unknown arm model {model!r}")
            found.append(Follower(arm["name"], arm["side"], lower, upper, model))
        except (KeyError, TypeError) as exc:
            raise _bad(path, f"rig_config arm {arm.get('name')!r} lacks {exc}") from exc
    if not found:
        raise _bad(path, "rig_config names no follower arm, so there are no joints to convert")
    return sorted(found, key=lambda f: (f.side != "left", f.name))


def _import_record(raw_dir: Path) -> ImportRecord | None:
    try:
        return read_import_record(raw_dir)
    except (OSError, ValueError) as exc:
        path = raw_dir / IMPORT_RECORD_FILE
        raise _bad(path, f"unreadable import record ({str(exc).splitlines()[0]})") from exc


def _imported_metadata(raw_dir: Path, record: ImportRecord, manifest: Manifest) -> RawMetadata:
    source = record.source(raw_dir)
    if record.problem:
        raise _bad(source, f"refused at import: {record.problem}")
    metadata_path = source / METADATA_FILE
    try:
        upstream = parse_upstream_metadata(metadata_path)
    except ValueError as exc:
        raise _bad(metadata_path, str(exc)) from None
    robot_path = source / ROBOT_DATA_FILE
    try:
        with robot_path.open("rb") as file, np.load(file, allow_pickle=False) as data:
            keys = list(data.files)
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, KeyError, zlib.error) as exc:
        raise _bad(robot_path, f"not a readable .npz ({exc})") from exc
    names = [e.path.removeprefix(f"{CAMERAS_DIR}/") for e in manifest.files
             if e.path.startswith(f"{CAMERAS_DIR}/")]  # fmt: skip
    try:
        return to_raw_metadata(upstream, record, keys, names)
    except ValidationError as exc:
        raise _bad(metadata_path, f"invalid upstream metadata: {_first_error(exc)}") from exc


def load_raw_episode(raw_dir: Path) -> RawEpisode:
    record = _import_record(raw_dir)
    metadata_path = raw_dir / METADATA_FILE
    manifest_path = raw_dir / MANIFEST_FILE
    manifest_bytes = manifest_path.read_bytes() if manifest_path.is_file() else None
    if record is not None:
        if manifest_bytes is None:
            raise _bad(manifest_path, "missing: the import record has no manifest (import again)")
        manifest = _manifest(manifest_path, manifest_bytes)
        metadata = _imported_metadata(raw_dir, record, manifest)
        episode = _episode(raw_dir, record.source(raw_dir), metadata, manifest, manifest_bytes,
                           candidates=record.reference_camera is None)  # fmt: skip
        return dataclasses.replace(episode, robot_on_host=True)
    try:
        metadata = RawMetadata.model_validate(_read_json(metadata_path))
    except ValidationError as exc:
        raise _bad(metadata_path, f"invalid metadata: {_first_error(exc)}") from exc
    if manifest_bytes is None:
        raise _bad(manifest_path, "missing: the episode was never committed (see `raiden recover`)")
    manifest = _manifest(manifest_path, manifest_bytes)
    return _episode(raw_dir, raw_dir, metadata, manifest, manifest_bytes, candidates=False)


def _manifest(path: Path, content: bytes) -> Manifest:
    try:
        return Manifest.model_validate_json(content)
    except ValidationError as exc:
        raise _bad(path, f"invalid manifest: {_first_error(exc)}") from exc


def _episode(raw_dir: Path, files_dir: Path, metadata: RawMetadata, manifest: Manifest,
             manifest_bytes: bytes, *, candidates: bool) -> RawEpisode:  # fmt: skip
    metadata_path = files_dir / METADATA_FILE
    manifest_path = raw_dir / MANIFEST_FILE
    if not manifest.complete or not metadata.complete:
        raise _bad(manifest_path, "the episode is marked incomplete; it is not converted")
    if manifest.episode_id != metadata.episode_id:
        raise _bad(
            manifest_path,
            f"episode id {manifest.episode_id} differs from metadata's {metadata.episode_id}",
        )
    if metadata.reference_camera not in metadata.cameras:
        raise _bad(
            metadata_path,
            f"reference camera {metadata.reference_camera!r} is not one "
            f"of the cameras {metadata.cameras}",
        )
    configs = {c["name"]: c for c in metadata.camera_config.get("cameras", []) if "name" in c}
    files: dict[str, Path] = {}
    order = [metadata.reference_camera] + [
        c for c in metadata.cameras if c != metadata.reference_camera
    ]
    for camera in order:
        files[camera] = _camera_file(files_dir, camera, manifest)
    names = [p.name for p in files.values()]
    return RawEpisode(
        raw_dir=raw_dir,
        metadata=metadata,
        manifest_sha256=hashlib.sha256(manifest_bytes).hexdigest(),
        camera_files=files,
        camera_configs={c: configs.get(c, {}) for c in order},
        followers=_followers(metadata, metadata_path),
        files_dir=files_dir,
        reference_candidates=tuple(camera_order(metadata.cameras, names)) if candidates else (),
    )


def _camera_file(raw_dir: Path, camera: str, manifest: Manifest) -> Path:
    prefix = f"{CAMERAS_DIR}/{camera}."
    entries = [e for e in manifest.files if e.path.startswith(prefix)]
    if not entries:
        raise _bad(raw_dir / CAMERAS_DIR, f"the manifest lists no recording for camera {camera!r}")
    path = raw_dir / entries[0].path
    if not path.is_file():
        raise _bad(path, f"missing (camera {camera!r}; the manifest lists it)")
    size = path.stat().st_size
    if size != entries[0].bytes:
        raise _bad(
            path,
            f"is {size} bytes, the manifest says {entries[0].bytes}: "
            "truncated or changed since recording",
        )
    return path


def _arm_key(key: str, prefixes: dict[str, str]) -> str:
    """`follower_l_joint_pos` -> `follower_left_joint_pos` (the arm's name)."""
    for prefix, name in prefixes.items():
        if key.startswith(prefix + "_"):
            return name + key[len(prefix) :]
    return key


def load_robot_data(raw: RawEpisode) -> RobotArrays:
    """robot_data.npz, checked: timestamps plus each follower's 7-D joints and commands,
    keyed by arm name."""
    path = raw.robot_file
    if not path.is_file():
        raise _bad(path, "missing")
    prefixes = raw.metadata.robot_key_prefixes()
    try:
        # An open file of our own, so a corrupt archive cannot leak numpy's handle.
        with path.open("rb") as file, np.load(file, allow_pickle=False) as data:
            arrays: RobotArrays = {_arm_key(key, prefixes): data[key] for key in data.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, KeyError, zlib.error) as exc:
        raise _bad(path, f"not a readable .npz ({exc})") from exc
    required = ["timestamps"] + [key for f in raw.followers for key in joint_keys(f)]
    missing = [key for key in required if key not in arrays]
    if missing:
        raise _bad(path, f"missing keys {missing}")
    samples = len(arrays["timestamps"])
    if samples < 2:
        raise _bad(path, f"holds {samples} robot samples; conversion needs two or more")
    wrong = [key for key, value in arrays.items() if len(value) != samples]
    if wrong:
        raise _bad(path, f"arrays {wrong} do not have one row per timestamp ({samples})")
    return arrays


def joint_keys(follower: Follower) -> tuple[str, str]:
    """robot_data.npz keys of a follower's measured and commanded 7-D joints."""
    return f"{follower.name}_joint_pos_7d", f"{follower.name}_joint_cmd"
