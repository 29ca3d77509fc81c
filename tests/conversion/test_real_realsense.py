"""Real D435 recordings (`shared/fixtures/real-realsense/`, see its README), wrapped into
upstream-layout episodes: import -> convert -> validate converts what each supports or
refuses it in one line naming the file, leaving nothing behind."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import pytest

from tests.conversion.real_realsense import (
    CAMERA,
    DEVICE_CLOCK_OFFSET_NS,
    LEROBOT_BAG,
    LIBREALSENSE_BAG,
    colour_times_ns,
    fixture_dir,
    run_episode,
    wrap_bag,
)


@pytest.fixture(scope="module")
def bags() -> Path:
    return fixture_dir()  # fails, saying where it looked, when the recordings are absent


def test_colour_without_depth_converts_and_the_checks_say_depth_is_missing(
    bags: Path, tmp_path: Path
) -> None:
    bag = bags / LEROBOT_BAG
    wrap_bag(bag, tmp_path / "up", "lab_look", 0, colour_times_ns(bag))
    outcome = run_episode("lerobot", str(tmp_path / "up"), str(tmp_path / "data"))
    assert outcome.result == "valid", outcome.message + outcome.output
    # Depth and colour never overlap in this recording: no frame gets depth, and the depth
    # check (a warning) says so; the five colour frames are the episode.
    assert "depth_valid_ratio: 0.0% valid depth pixels in depth/d435" in outcome.message
    processed = tmp_path / "data" / "processed" / "lab_look" / "0000"
    assert len(list((processed / "rgb" / CAMERA).glob("*.png"))) == 5
    metadata = json.loads((processed / "metadata.json").read_text())
    assert metadata["frames_without_depth"] == {CAMERA: 5} and metadata["frame_count"] == 5


def test_a_single_colour_frame_is_refused_in_one_line_leaving_nothing(
    bags: Path, tmp_path: Path
) -> None:
    bag = bags / LIBREALSENSE_BAG
    wrap_bag(bag, tmp_path / "up", "office", 0, colour_times_ns(bag), DEVICE_CLOCK_OFFSET_NS)
    outcome = run_episode("librealsense", str(tmp_path / "up"), str(tmp_path / "data"))
    assert outcome.result == "refused", outcome
    assert outcome.message.startswith(str(tmp_path / "up" / "office" / "0000" / "cameras"))
    assert "1 frame(s); conversion needs two or more" in outcome.message
    assert "\n" not in outcome.message and outcome.output == "" and outcome.leftovers == []


def test_a_device_clock_without_an_offset_is_refused_naming_the_metadata(
    bags: Path, tmp_path: Path
) -> None:
    bag = bags / LIBREALSENSE_BAG
    wrap_bag(bag, tmp_path / "up", "office", 0, colour_times_ns(bag))
    outcome = run_episode("no-offset", str(tmp_path / "up"), str(tmp_path / "data"))
    assert outcome.result == "refused" and outcome.output == "", outcome
    assert "metadata.json: no clock offset samples for camera 'd435'" in outcome.message


FUZZ_SEED = 20261217
#: 50 damaged copies of each bag in the suite (a fixed seed, so always the same 100); the
#: full set of 200 that docs/conversion.md reports: RAIDEN_FUZZ_PER_BAG=100.
FUZZ_PER_BAG = int(os.environ.get("RAIDEN_FUZZ_PER_BAG", "50"))
FUZZ_WORKERS = 4
VARIANT_TIMEOUT_S = 30.0
HANG_S = 4 * VARIANT_TIMEOUT_S  # waiting on a result also waits for the one before it
# (a worker whose variant hangs dumps its stacks after 90 s, then exits)


@pytest.mark.slow
def test_damaged_real_bags_never_crash_hang_or_print(bags: Path) -> None:
    """Truncated, zero-filled and bit-flipped copies of both bags (seeded), in worker
    processes: each ends within 30 s as valid, converted, or refused with one line and no
    output; none with a traceback, and none kills its process (librealsense's bag reader
    segfaulted on some: a .bag is now decoded in a child process, whose death is one line)."""
    import multiprocessing

    from tests.conversion.real_realsense import run_variant, variants

    inputs = {
        LEROBOT_BAG: (colour_times_ns(bags / LEROBOT_BAG), None),
        LIBREALSENSE_BAG: (colour_times_ns(bags / LIBREALSENSE_BAG), DEVICE_CLOCK_OFFSET_NS),
    }
    sizes = {name: (bags / name).stat().st_size for name in inputs}
    todo = variants(sizes, FUZZ_PER_BAG, FUZZ_SEED)
    context = multiprocessing.get_context("spawn")  # no fork of a process with SDK threads
    # Four workers on two cores: most of a damaged copy's time is the reader waiting for a
    # playback that stopped short; each .bag is decoded in a child of its worker, as always.
    with context.Pool(FUZZ_WORKERS, maxtasksperchild=50) as pool:
        pending = [(v, pool.apply_async(run_variant, (v, str(bags), *inputs[v.bag])))
                   for v in todo]  # fmt: skip
        outcomes = []
        for variant, result in pending:
            try:  # in order, two at a time: a hang shows here; slowness in `seconds` below
                outcomes.append(result.get(timeout=HANG_S))
            except multiprocessing.TimeoutError:
                stacks = [log.read_text() for log in Path(tempfile.gettempdir()).glob(
                    "raiden-fuzz-hang-*.txt") if log.stat().st_size]  # fmt: skip
                pytest.fail(f"{variant.name} hung: no result within {HANG_S} s\n"
                            + "\n".join(stacks)[-6000:])  # fmt: skip
    crashed = [o for o in outcomes if o.result == "crashed"]
    assert not crashed, crashed[0].message
    slow = [o for o in outcomes if o.seconds > VARIANT_TIMEOUT_S]
    assert not slow, [(o.name, o.seconds) for o in slow]
    refused = [o for o in outcomes if o.result == "refused"]
    noisy = [o for o in refused if o.output or "\n" in o.message or o.leftovers]
    assert not noisy, [(o.name, o.message, o.output, o.leftovers) for o in noisy[:3]]
    assert all(o.message.startswith(("import ", "/")) for o in refused)
    counts = {r: sum(o.result == r for o in outcomes) for r in ("valid", "converted", "refused")}
    assert len(outcomes) == 2 * FUZZ_PER_BAG and counts["refused"] >= FUZZ_PER_BAG // 2, counts
