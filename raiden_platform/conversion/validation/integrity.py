"""The file checks of an episode: both manifests against the files, the processed output
against its source manifest, and the raw camera containers (SVO2, rosbag2 .db3, .bag)."""

from __future__ import annotations

import contextlib
import sqlite3
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from raiden_platform.atomic_files import sha256_file
from raiden_platform.conversion.readers.guard import as_data_error
from raiden_platform.conversion.readers.realsense_reader import count_container_frames
from raiden_platform.conversion.readers.rosbag1_full import full_read_problems
from raiden_platform.conversion.readers.rosbag1_index import chunk_problems, read_bag_index
from raiden_platform.conversion.readers.svo2_inspector import inspect_svo2
from raiden_platform.conversion.validation.checks import Finding
from raiden_platform.conversion.validation.inputs import (
    EpisodeInputs,
    InputError,
    load_manifest_entries,
    lookup,
)
from raiden_platform.episode import (
    CAMERAS_DIR,
    IMPORT_RECORD_FILE,
    MANIFEST_FILE,
    ManifestEntry,
)
from raiden_platform.errors import EpisodeDataError
from raiden_platform.manifest_paths import path_problem

_SHOWN_PROBLEMS = 5


def _sha256_or_problem(path: Path) -> str:
    try:
        return sha256_file(path)
    except OSError as exc:
        return f"unreadable ({exc.strerror or exc})"


def _summary(problems: list[str], what: str) -> str:
    shown = "; ".join(problems[:_SHOWN_PROBLEMS])
    more = (
        f"; and {len(problems) - _SHOWN_PROBLEMS} more" if len(problems) > _SHOWN_PROBLEMS else ""
    )
    count = f"{len(problems)} problem{'s' if len(problems) != 1 else ''}"
    return f"{count} with {what}: {shown}{more}"


def check_manifest(directory: Path, hash_threads: int, files_dir: Path | None = None) -> Finding:
    """Every file the manifest lists exists with its size and sha256, and nothing else is
    there. Sizes first (cheap); only files of the right size are hashed, in a thread pool
    (sha256 releases the GIL, so the threads read and hash in parallel). An imported
    episode's manifest is in `directory`, its files in `files_dir` (upstream's directory)."""
    manifest_path = directory / MANIFEST_FILE
    directory = files_dir or directory
    entries, fields = load_manifest_entries(manifest_path).get()
    problems: list[str] = []
    if fields.get("complete") is False:
        problems.append(f"{MANIFEST_FILE} says the episode is incomplete")
    to_hash: list[ManifestEntry] = []
    for entry in entries:
        if (unsafe := path_problem(entry.path)) is not None:
            problems.append(f"{entry.path!r}: not a path inside the episode ({unsafe})")
            continue
        try:
            size = (directory / entry.path).stat().st_size
        except OSError:
            problems.append(f"{entry.path}: missing")
            continue
        if size != entry.bytes:
            problems.append(f"{entry.path}: {size} bytes, the manifest says {entry.bytes}")
        else:
            to_hash.append(entry)
    with ThreadPoolExecutor(max_workers=max(1, hash_threads)) as pool:
        digests = list(pool.map(_sha256_or_problem, [directory / e.path for e in to_hash]))
    for entry, digest in zip(to_hash, digests, strict=True):
        if digest != entry.sha256:
            unreadable = digest.startswith("unreadable")
            problems.append(f"{entry.path}: {digest if unreadable else 'sha256 differs'}")
    listed = {entry.path for entry in entries}
    on_disk = (p.relative_to(directory).as_posix() for p in directory.rglob("*") if p.is_file())
    problems += [f"{path}: not in the manifest" for path in sorted(on_disk)
                 if path not in listed and path not in (MANIFEST_FILE, IMPORT_RECORD_FILE)
                 and not path.endswith(".partial")]  # fmt: skip
    if not problems:
        return Finding(True, 0.0, 0.0, f"{len(entries)} files match {manifest_path}")
    return Finding(False, float(len(problems)), 0.0, _summary(problems, str(manifest_path)))


def check_source_manifest(inputs: EpisodeInputs) -> Finding:
    """The processed metadata's source_manifest_sha256 is the sha256 of the raw manifest.json
    file: the output was converted from these raw files and no others."""
    expected = lookup(inputs.metadata, "source_manifest_sha256")
    raw_manifest = inputs.raw_dir / MANIFEST_FILE
    if not raw_manifest.is_file():
        raise InputError(raw_manifest, "missing")
    actual = _sha256_or_problem(raw_manifest)
    if actual == expected:
        return Finding(True, None, None, f"converted from {raw_manifest} (sha256 {actual[:12]})")
    return Finding(False, None, None, f"{inputs.metadata.path}: source_manifest_sha256 "
                   f"{str(expected)[:12]}… is not {raw_manifest} ({actual[:12]}…)")  # fmt: skip


def _sqlite_problems(path: Path) -> list[str]:
    try:
        uri = f"{path.resolve().as_uri()}?mode=ro"
        with contextlib.closing(sqlite3.connect(uri, uri=True)) as connection:
            rows = connection.execute("PRAGMA integrity_check").fetchall()
    except sqlite3.Error as exc:
        return [f"sqlite: {exc}"]
    return [] if rows == [("ok",)] else [f"sqlite integrity_check: {rows[0][0]}"]


def _bag_problems(path: Path) -> list[str]:
    """A ROS1 bag's index is readable and agrees with every chunk's own index records, and
    every chunk decompresses and every message in it parses (`rosbag1_full`)."""
    if path.stat().st_size == 0:
        return ["empty file"]
    # The index first (cheap); then every chunk decompressed, where most damage shows.
    return chunk_problems(path, read_bag_index(path)) or full_read_problems(path)


def _container_problems(path: Path) -> tuple[list[str], str]:
    """What is wrong with one container, and what was found when nothing is."""
    try:
        if path.suffix == ".svo2":
            report = inspect_svo2(path)
            return report.problems, f"{report.frame_count} frames"
        if path.suffix == ".db3":
            problems = _sqlite_problems(path)
        elif path.suffix == ".bag":
            problems = _bag_problems(path)
        else:
            return [f"not a camera container ({path.suffix})"], ""
        if problems:  # counting would only repeat the same damage
            return problems, ""
        counts = count_container_frames(path)
        if not counts.get("color"):
            problems.append("no colour frames")
        return problems, ", ".join(f"{n} {stream}" for stream, n in counts.items())
    except EpisodeDataError as exc:
        return [str(exc)], ""
    except OSError as exc:
        return [f"unreadable ({exc.strerror or exc})"], ""
    except Exception as exc:  # whatever a container library raises on a damaged file
        return [str(as_data_error(path, exc))], ""


def check_containers(inputs: EpisodeInputs) -> Finding:
    """Each camera has a container in raw cameras/, and every container reads whole."""
    containers = inputs.containers()
    stems = {path.stem for path in containers}
    problems = [f"{CAMERAS_DIR}/{camera}.*: no recording for camera {camera}"
                for camera in inputs.cameras if camera not in stems]  # fmt: skip
    bad, found = len(problems), []
    for path in containers:
        trouble, facts = _container_problems(path)
        name = f"{CAMERAS_DIR}/{path.name}"
        problems += [f"{name}: {problem}" for problem in trouble]
        bad += bool(trouble)
        found.append(f"{name}: {facts}")
    if not problems:
        return Finding(True, 0.0, 0.0, "; ".join(found))
    return Finding(False, float(bad), 0.0, _summary(problems, str(inputs.files_dir / CAMERAS_DIR)))
