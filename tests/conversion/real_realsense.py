"""The two real D435 `.bag` recordings of `shared/fixtures/real-realsense/` (never committed:
see its README), wrapped into upstream-layout episodes, and a worker that runs one episode
through import -> convert -> validate the way `raiden convert` does, reporting what it printed.

The robot data is synthetic (two arms at rest, 100 Hz, host time as upstream's), covering
each recording's colour frames with 0.2 s to spare."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
FIXTURE_DIRS = (ROOT.parent / "shared" / "fixtures" / "real-realsense",
                Path("/work/shared/fixtures/real-realsense"))  # fmt: skip
LEROBOT_BAG = "d435_lerobot_test_rs.bag"  # colour and depth never overlap; global time
LIBREALSENSE_BAG = "d435_librealsense_single_depth_color_640x480.bag"  # 1 colour, device clock
CAMERA = "d435"
#: The second bag's device clock is ~360.8 s; upstream would have measured this offset.
DEVICE_CLOCK_OFFSET_NS = 1_765_000_000_000_000_000


def fixture_dir() -> Path:
    for directory in FIXTURE_DIRS:
        if (directory / LEROBOT_BAG).is_file() and (directory / LIBREALSENSE_BAG).is_file():
            return directory
    raise FileNotFoundError(
        "the real RealSense recordings are not here: looked in "
        + " and ".join(str(d) for d in FIXTURE_DIRS)
        + f" for {LEROBOT_BAG} and {LIBREALSENSE_BAG} (see the steering repo's shared/fixtures/)"
    )


def colour_times_ns(bag: Path) -> list[int]:
    """The colour frames' timestamps as recorded (ms on the recording's clock, in ns)."""
    from raiden_platform.conversion.readers.realsense_reader import read_realsense_frames

    return [round(f.timestamp_ms * 1e6) for f in read_realsense_frames(bag, streams=("color",))]


def wrap_bag(bag: Path, root: Path, task: str, index: int, frame_times_ns: list[int],
             offset_ns: int | None = None) -> Path:  # fmt: skip
    """`root/<task>/<NNNN>/` in upstream's layout with `bag` as its one camera. `offset_ns`:
    upstream's realsense_clock_offsets value (host - camera) for a device-clock recording."""
    directory = root / task / f"{index:04d}"
    (directory / "cameras").mkdir(parents=True)
    shutil.copyfile(bag, directory / "cameras" / f"{CAMERA}.bag")
    host = [t + (offset_ns or 0) for t in frame_times_ns]
    start, end = min(host) - 200_000_000, max(host) + 200_000_000
    stamps = np.arange(start, end, 10_000_000, dtype=np.int64)
    n = len(stamps)
    arrays: dict[str, Any] = {"timestamps": stamps}
    for side in "lr":
        for obs in ("joint_pos", "joint_vel", "joint_eff"):
            arrays[f"leader_{side}_{obs}"] = np.zeros((n, 6))
            arrays[f"follower_{side}_{obs}"] = np.zeros((n, 6))
        for obs, value in (("gripper_pos", 1.0), ("gripper_vel", 0.0), ("gripper_eff", 0.0)):
            arrays[f"follower_{side}_{obs}"] = np.full((n, 1), value)
        seven = np.hstack([np.zeros((n, 6)), np.ones((n, 1))]).astype(np.float32)
        arrays[f"follower_{side}_joint_pos_7d"] = seven
        arrays[f"follower_{side}_joint_cmd"] = seven.copy()
    np.savez_compressed(directory / "robot_data.npz", **arrays)
    seconds = (end - start) / 1e9
    metadata = {
        "task_name": task, "task_instruction": "look around", "timestamp": "2026-05-13T10:00:00",
        "duration_s": round(seconds, 3), "robot_frames": n, "robot_hz": round(n / seconds, 1),
        "cameras": [CAMERA], "camera_fps": 30, "control": "leader", "complete": True,
        "converted": False, "camera_start_times_ns": {CAMERA: int(start)},
    }  # fmt: skip
    if offset_ns is not None:
        metadata["realsense_clock_offsets"] = {CAMERA: offset_ns}
    (directory / "metadata.json").write_text(json.dumps(metadata, indent=2))
    return directory


@dataclass(frozen=True)
class Outcome:
    name: str
    result: str  # "valid", "converted" (checks failed), "refused" (one line), "crashed"
    message: str
    output: str  # what the run wrote to stdout and stderr (C libraries included)
    seconds: float
    leftovers: list[str]


def _configure_logging() -> None:
    """As the CLI does: raiden_platform's warnings and up reach stderr."""
    import logging

    handler = logging.StreamHandler()
    root = logging.getLogger("raiden_platform")
    root.handlers[:] = [handler]
    root.setLevel("WARNING")
    root.propagate = False


def run_episode(name: str, source_root: str, data_dir: str) -> Outcome:
    """Import every upstream episode under `source_root` into `data_dir` (SQLite), convert
    and validate it; fd 1 and 2 are captured, so whatever a C library prints is seen too."""
    started = time.perf_counter()
    with tempfile.TemporaryFile(mode="w+b") as capture:
        saved = os.dup(1), os.dup(2)
        os.dup2(capture.fileno(), 1)
        os.dup2(capture.fileno(), 2)
        try:
            result, message = _run(Path(source_root), Path(data_dir))
        finally:
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])
        capture.seek(0)
        output = capture.read().decode(errors="replace")
    processed = Path(data_dir) / "processed"
    leftovers = sorted(str(p.relative_to(processed)) for p in processed.glob("*/*")
                       if result == "refused" or p.name.startswith("."))  # fmt: skip
    return Outcome(name, result, message, output, time.perf_counter() - started, leftovers)


_TEMPLATE: list[Path] = []


def _migrated_template() -> Path:
    """A database at the current schema, made once per process and copied per episode."""
    if not _TEMPLATE:
        import atexit

        from raiden_platform.db import migrate
        from raiden_platform.db.engine import make_engine

        path = Path(tempfile.mkdtemp(prefix="fuzz-db-")) / "template.db"
        atexit.register(shutil.rmtree, path.parent, True)
        engine = make_engine(f"sqlite:///{path}")
        migrate.upgrade(engine)
        engine.dispose()
        _TEMPLATE.append(path)
    return _TEMPLATE[0]


def _run(source_root: Path, data_dir: Path) -> tuple[str, str]:
    from raiden_platform.conversion.pipeline import convert_episode
    from raiden_platform.conversion.validation import ValidationThresholds, validate_episode
    from raiden_platform.db.engine import make_engine, make_session_factory
    from raiden_platform.errors import EpisodeDataError
    from raiden_platform.recording.upstream_import import import_directory

    _configure_logging()
    data_dir.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(_migrated_template(), data_dir / "raiden.db")
    engine = make_engine(f"sqlite:///{data_dir / 'raiden.db'}")
    try:
        sessions = make_session_factory(engine)
        (imported,) = import_directory(sessions, source_root, data_dir, "imported", "lab")
        if imported.outcome != "imported":
            return "refused", f"import {imported.outcome}: {imported.reason}"
        raw = data_dir / "raw" / imported.task / f"{imported.index:04d}"
        out = data_dir / "processed" / imported.task / f"{imported.index:04d}"
        try:
            convert_episode(raw, out)
        except EpisodeDataError as exc:
            return "refused", str(exc)
        report = validate_episode(raw, out, ValidationThresholds())
        failed = "; ".join(f"{c.name}: {c.message}" for c in report.checks if not c.passed)
        return ("valid" if report.passed else "converted"), failed
    except Exception:  # what the test is there to catch: a traceback instead of one line
        return "crashed", traceback.format_exc()
    finally:
        engine.dispose()


# --- damaged copies, for the fuzz test ------------------------------------------------------


@dataclass(frozen=True)
class Variant:
    bag: str  # file name in the fixture dir
    kind: str  # "truncate", "zero", "flip"
    offsets: tuple[int, ...]  # truncate: (size,); zero: (start, length); flip: bit positions

    @property
    def name(self) -> str:
        return f"{self.bag}:{self.kind}{list(self.offsets)}"

    def damage(self, data: bytes) -> bytes:
        if self.kind == "truncate":
            return data[: self.offsets[0]]
        buffer = bytearray(data)
        if self.kind == "zero":
            start, length = self.offsets
            buffer[start : start + length] = bytes(len(buffer[start : start + length]))
        else:
            for bit in self.offsets:
                buffer[bit // 8] ^= 1 << (bit % 8)
        return bytes(buffer)


def variants(sizes: dict[str, int], per_bag: int, seed: int) -> list[Variant]:
    """`per_bag` damaged copies of each bag, a third of each kind, from `seed`."""
    import random

    rng = random.Random(seed)
    found = []
    for bag, size in sorted(sizes.items()):
        for i in range(per_bag):
            kind = ("truncate", "zero", "flip")[i % 3]
            if kind == "truncate":
                offsets: tuple[int, ...] = (rng.randrange(0, size),)
            elif kind == "zero":
                offsets = (rng.randrange(0, size), rng.choice((1, 16, 512, 4096, 65536)))
            else:
                offsets = tuple(sorted(rng.randrange(0, size * 8)
                                       for _ in range(rng.choice((1, 2, 8)))))  # fmt: skip
            found.append(Variant(bag, kind, offsets))
    return found


def run_variant(variant: Variant, bags_dir: str, times_ns: list[int],
                offset_ns: int | None) -> Outcome:  # fmt: skip
    """One damaged copy, wrapped, imported, converted and validated in a scratch dir."""
    import faulthandler

    # A variant that hangs leaves its threads' stacks here, then ends its worker.
    with hang_log(os.getpid()).open("w") as log:
        faulthandler.dump_traceback_later(HANG_DUMP_S, exit=True, file=log)
        try:
            with tempfile.TemporaryDirectory(prefix="fuzz-") as scratch:
                root = Path(scratch)
                source = wrap_bag(Path(bags_dir) / variant.bag, root / "up", "fuzz", 0,
                                  times_ns, offset_ns)  # fmt: skip
                camera = source / "cameras" / f"{CAMERA}.bag"
                camera.write_bytes(variant.damage(camera.read_bytes()))
                return run_episode(variant.name, str(root / "up"), str(root / "data"))
        finally:
            faulthandler.cancel_dump_traceback_later()


HANG_DUMP_S = 90.0


def hang_log(pid: int) -> Path:
    return Path(tempfile.gettempdir()) / f"raiden-fuzz-hang-{pid}.txt"
