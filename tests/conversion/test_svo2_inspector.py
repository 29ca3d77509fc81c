"""The SVO2 container inspector, on files from the fake pyzed.sl and on hand-made MCAP files
(tests/conversion/svo2_files.py), healthy and broken. No real SVO2 file exists here."""

from __future__ import annotations

import logging
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.writer import CompressionType

from raiden_platform.conversion.readers.svo2_inspector import (
    FOOTER_DTYPE,
    Svo2Report,
    analyse_timing,
    inspect_svo2,
)
from raiden_platform.errors import EpisodeDataError, RaidenError
from tests.conversion import svo2_files as files
from tests.conversion.svo2_files import PERIOD_NS, SERIAL, TOPIC, regular_times, write_svo2
from tests.fixtures.pyzed_fake import fake_pyzed

CASES = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@pytest.fixture
def sl(monkeypatch: pytest.MonkeyPatch) -> Iterator[ModuleType]:
    """The FAKE pyzed.sl with one ZED attached, on sys.path for this test only."""
    yield from fake_pyzed(monkeypatch, SERIAL)


def _expected_backwards(times: list[int]) -> tuple[int, ...]:
    return tuple(i for i in range(1, len(times)) if times[i] < times[i - 1])


# -- healthy files ---------------------------------------------------------------------------


def test_a_healthy_file_reports_every_fact_and_no_problem(tmp_path: Path) -> None:
    times = regular_times(95)
    report = inspect_svo2(write_svo2(tmp_path / "scene.svo2", times))
    assert report.problems == []
    assert report.magic_ok and report.has_summary and not report.truncated
    assert report.library == files.LIBRARY and report.profile == ""
    assert report.camera_channels == (TOPIC,) and report.video_topic == TOPIC
    assert report.video_encoding == "zed_sdk_encoded"
    assert report.message_counts == {"svo_header": 1, TOPIC: 95, "svo_footer": 1}
    header = report.header
    assert header is not None
    assert (header.serial_number, header.width_px, header.height_px, header.fps) == (
        SERIAL, 1280, 720, 30,
    )  # fmt: skip
    assert (header.zed_sdk_version, header.format_version, header.imu_frequency_hz) == (
        "5.1.2", "2.0.5", 400.0,
    )  # fmt: skip
    assert report.frame_count == 95
    assert report.frame_log_times_ns.dtype == np.int64
    assert report.frame_log_times_ns.tolist() == times
    assert report.frame_sizes_bytes.tolist() == [len(files.frame_message(0, times[0]))] * 95
    assert report.svo_footer_times is not None and report.svo_footer_times.tolist() == times
    timing = report.timing
    assert timing.nominal_period_ns == round(1e9 / 30)
    assert (timing.gap_count, timing.duplicate_count, timing.backwards_at) == (0, 0, ())


def test_frame_footers_are_decoded_field_by_field(tmp_path: Path) -> None:
    times = regular_times(65)
    footers = inspect_svo2(write_svo2(tmp_path / "scene.svo2", times)).footers
    assert footers is not None and footers.dtype == FOOTER_DTYPE and FOOTER_DTYPE.itemsize == 56
    assert set(footers["width"]) == {2560} and set(footers["height"]) == {720}
    assert footers["timestamp"].tolist() == times
    assert set(footers["payload_size"]) == {32}
    assert np.flatnonzero(footers["frame_type"] == 3).tolist() == [0, 30, 60]
    assert footers["last_keyframe_index"][:32].tolist() == [0] * 30 + [30, 30]
    assert footers["guess_frame_id"].tolist() == list(range(65))
    assert set(footers["guess_magic"]) == {0x5C002C00}
    guessed = [name for name in FOOTER_DTYPE.names or () if name.startswith("guess_")]
    assert guessed == [
        "guess_magic", "guess_0x0c", "guess_0x10", "guess_0x14", "guess_frame_id",
        "guess_keyframe_tag",
    ]  # fmt: skip


@pytest.mark.parametrize(
    ("compression", "chunk_size", "use_chunking"),
    [
        (CompressionType.NONE, 700, True),
        (CompressionType.ZSTD, 1 << 20, True),
        (CompressionType.LZ4, 2000, True),
        (CompressionType.NONE, 0, False),  # messages straight in the data section
    ],
)
def test_chunking_and_compression_do_not_change_the_answer(
    tmp_path: Path, compression: CompressionType, chunk_size: int, use_chunking: bool
) -> None:
    times = regular_times(120)
    path = write_svo2(
        tmp_path / "s.svo2", times, compression=compression, chunk_size=chunk_size,
        use_chunking=use_chunking,
    )  # fmt: skip
    report = inspect_svo2(path)
    assert report.problems == []
    assert report.frame_log_times_ns.tolist() == times


def test_other_spellings_the_reference_allows(tmp_path: Path) -> None:
    # §3: OS2's code reads lower-case header keys; §8: the footer may be base64 u64s.
    header = files.header_json(zed_sdk_version="5.0.0", imu_frequency_hz=200.0)
    header = header.replace(b'"ZED_SDK_version"', b'"other"').replace(b'"IMU_frequency"', b'"x"')
    times = regular_times(10)
    report = inspect_svo2(write_svo2(tmp_path / "s.svo2", times, header=header, footer="base64"))
    assert report.problems == []
    assert report.header is not None
    assert (report.header.zed_sdk_version, report.header.imu_frequency_hz) == ("5.0.0", 200.0)
    assert report.svo_footer_times is not None and report.svo_footer_times.tolist() == times


def test_a_recording_by_the_fake_zed_camera(sl: ModuleType, tmp_path: Path) -> None:
    from raiden_platform.devices.zed import ZedCamera

    path = tmp_path / "scene.svo2"
    with ZedCamera("scene", serial=str(SERIAL), fps=60) as camera:
        camera.start_recording(path)
        grabbed = [camera.grab() for _ in range(12)]
        camera.stop_recording()
    stamps = [frame.timestamp_ns for frame in grabbed if frame is not None]
    report = inspect_svo2(path)
    # The fake skips frames when this test is slow, as a real camera does: gaps are allowed.
    assert [p for p in report.problems if "gaps over" not in p] == []
    assert report.library is not None and report.library.startswith("libmcap stereolabs")
    assert report.header is not None and report.header.fps == 60
    assert report.frame_log_times_ns.tolist() == stamps
    assert report.footers is not None and report.footers["timestamp"].tolist() == stamps
    assert report.footers["frame_type"][0] == 3  # the fake's first frame is a keyframe


def test_a_few_thousand_frames_from_the_fake_writer_inspect_quickly(
    sl: ModuleType, tmp_path: Path
) -> None:
    path = tmp_path / "long.svo2"
    writer = sl._Svo2LikeWriter(str(path), SERIAL, sl.Resolution(1280, 720), 30, sl.SVO_COMPRESSION_MODE.H264)  # fmt: skip  # noqa: E501
    times = regular_times(3000)
    for t in times:
        writer.add_frame(t)
    writer.finish()
    start = time.perf_counter()
    report = inspect_svo2(path)
    elapsed_s = time.perf_counter() - start
    assert report.problems == [] and report.frame_log_times_ns.tolist() == times
    assert elapsed_s < 3.0  # about 0.05 s here; this only catches an accidental O(n^2)


# -- broken files ----------------------------------------------------------------------------


@pytest.mark.parametrize("content", [b"", b"hello", b"\x89PNG\r\n\x1a\n" + bytes(100)])
def test_not_an_mcap_file(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "scene.svo2"
    path.write_bytes(content)
    report = inspect_svo2(path)
    assert not report.magic_ok
    assert report.problems == ["not an MCAP file (bad magic)"]
    assert report.frame_count == 0 and report.size_bytes == len(content)


def test_a_file_that_cannot_be_read_raises_naming_it(tmp_path: Path) -> None:
    for path in (tmp_path / "missing.svo2", tmp_path):
        with pytest.raises(EpisodeDataError, match="cannot read SVO2 file") as caught:
            inspect_svo2(path)
        assert caught.value.path == str(path) and str(path) in str(caught.value)
        assert isinstance(caught.value, RaidenError)


def test_a_crash_leaves_no_summary_and_the_flushed_frames_readable(tmp_path: Path) -> None:
    times = regular_times(200)
    path = write_svo2(tmp_path / "s.svo2", times, finish=False, chunk_size=2000, footer="none")
    report = inspect_svo2(path)
    assert report.truncated and not report.has_summary
    readable = report.frame_count
    assert 150 < readable < 200  # the writer's last chunk never reached the disk
    assert report.frame_log_times_ns.tolist() == times[:readable]
    assert report.problems[0].startswith("no summary section: file was not finalised (crash?)")
    assert report.problems[0].endswith(f"{readable} frames readable")
    assert "ends at byte" in report.problems[0]  # the crash came between two records
    assert len(report.problems) == 1  # no svo_footer is expected from a crashed file


def test_a_file_cut_inside_a_record(tmp_path: Path) -> None:
    data = write_svo2(tmp_path / "s.svo2", regular_times(200), chunk_size=2000).read_bytes()
    cut = tmp_path / "cut.svo2"
    cut.write_bytes(data[: len(data) // 2])
    report = inspect_svo2(cut)
    assert report.truncated and 0 < report.frame_count < 200
    assert "is cut short" in report.problems[0]


@given(cut_at=st.integers(min_value=0, max_value=10_000))
@CASES
def test_a_file_cut_anywhere_never_raises_and_keeps_a_prefix(cut_at: int) -> None:
    times = regular_times(60)
    with tempfile.TemporaryDirectory() as tmp:
        whole = write_svo2(Path(tmp) / "s.svo2", times, chunk_size=500).read_bytes()
        cut = Path(tmp) / "cut.svo2"
        cut.write_bytes(whole[: cut_at % len(whole)])
        report = inspect_svo2(cut)
    assert report.problems  # a cut file is never healthy
    n = report.frame_count
    assert report.frame_log_times_ns.tolist() == times[:n]
    if report.magic_ok:
        assert report.truncated or "closing MCAP magic" in " ".join(report.problems)


@given(position=st.integers(min_value=8), flip=st.integers(min_value=1, max_value=255))
@CASES
def test_a_damaged_byte_never_crashes_the_inspector(position: int, flip: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        data = bytearray(write_svo2(Path(tmp) / "s.svo2", regular_times(40), chunk_size=800)
                         .read_bytes())  # fmt: skip
        data[position % len(data)] ^= flip
        path = Path(tmp) / "damaged.svo2"
        path.write_bytes(bytes(data))
        report = inspect_svo2(path)
    assert isinstance(report, Svo2Report)


def test_a_damaged_chunk_fails_its_crc_and_the_summary_counts_disagree(tmp_path: Path) -> None:
    path = write_svo2(tmp_path / "s.svo2", regular_times(100), chunk_size=1000)
    data = bytearray(path.read_bytes())
    data[data.index(b"\xab" * 8, len(data) // 2)] ^= 0xFF  # a byte of some frame's payload
    path.write_bytes(bytes(data))
    report = inspect_svo2(path)
    crc = [p for p in report.problems if "is damaged: crc validation failed" in p]
    assert len(crc) == 1
    lost = 100 - report.frame_count
    assert lost > 0
    assert f"the summary counts 100 messages on {TOPIC}; {100 - lost} were read" in report.problems
    assert report.timing.gap_count == 1  # the skipped chunk leaves a hole in the frame times


def test_timestamps_backwards_duplicated_and_with_a_gap(tmp_path: Path) -> None:
    times = regular_times(60)
    times[17] = times[16] - 1_000  # steps back
    times[30] = times[29]  # repeated
    times[45:] = [t + 4 * PERIOD_NS for t in times[45:]]  # 4 frames missing before frame 45
    report = inspect_svo2(write_svo2(tmp_path / "s.svo2", times))
    assert report.frame_log_times_ns.tolist() == times  # file order, not sorted
    assert report.problems == [
        "timestamps go backwards at frame 17",
        "1 duplicate timestamps (first at frame 30)",
        "3 gaps over 1.5 frame periods (largest 166.7 ms, before frame 45): about 6 frames dropped",
    ]  # frames 18 and 31 come two periods after the early and the repeated stamp: two "gaps"
    assert report.timing.backwards_at == (17,) and report.timing.largest_interval_at == 45


def test_zero_frames(tmp_path: Path) -> None:
    report = inspect_svo2(write_svo2(tmp_path / "s.svo2", []))
    assert report.problems == ["no video frames"]
    assert report.frame_log_times_ns.shape == (0,) and report.frame_sizes_bytes.shape == (0,)


def test_an_unrelated_mcap_file(tmp_path: Path) -> None:
    report = inspect_svo2(files.write_unrelated_mcap(tmp_path / "imu.mcap"))
    assert report.magic_ok and report.has_summary and report.message_counts == {"/imu": 10}
    assert report.problems == [
        "written by 'python mcap', not the ZED SDK ('libmcap stereolabs')",
        "svo_header: missing",
        "no Camera_SN<serial>/side_by_side channel (no ZED video)",
    ]


def test_without_svo_header_the_period_comes_from_the_frames(tmp_path: Path) -> None:
    times = regular_times(40)
    times[20:] = [t + 2 * PERIOD_NS for t in times[20:]]
    report = inspect_svo2(write_svo2(tmp_path / "s.svo2", times, with_header=False))
    assert report.header is None and report.problems[0] == "svo_header: missing"
    assert abs((report.timing.nominal_period_ns or 0) - PERIOD_NS) <= 1
    assert report.timing.gap_count == 1 and report.timing.dropped_frames_estimate == 2


@pytest.mark.parametrize(
    ("header", "problem"),
    [
        (b"not json", "svo_header: Expecting value"),
        (b'{"header": 5}', "svo_header: no base64 'header' field"),
        (b'{"header": "AAAA"}', "svo_header: the binary header has 3 bytes, not 128"),
        (
            files.header_json(serial=123),
            f"svo_header names camera 123, the video channel is {TOPIC}",
        ),
    ],
)
def test_a_bad_svo_header(tmp_path: Path, header: bytes, problem: str) -> None:
    report = inspect_svo2(write_svo2(tmp_path / "s.svo2", regular_times(5), header=header))
    assert [p for p in report.problems if p.startswith(problem)] != [], report.problems


def test_svo_footer_missing_or_disagreeing(tmp_path: Path) -> None:
    missing = inspect_svo2(write_svo2(tmp_path / "a.svo2", regular_times(5), footer="none"))
    assert missing.problems == ["svo_footer: missing, so the recording was not closed cleanly"]
    other = files.TOPIC.replace(str(SERIAL), "1")
    extra = inspect_svo2(write_svo2(tmp_path / "b.svo2", regular_times(5), topic=other))
    assert f"svo_header names camera {SERIAL}, the video channel is {other}" in extra.problems


def test_frames_without_the_documented_layout(tmp_path: Path) -> None:
    def jpeg_strip(index: int, t: int) -> bytes:  # §5b: a 40-byte prefix and no footer
        return bytes(40) + b"\xff\xd8" + bytes(200)

    report = inspect_svo2(write_svo2(tmp_path / "a.svo2", regular_times(5), frame=jpeg_strip))
    assert report.footers is None and report.problems == []  # another mode, not damage

    def mixed(index: int, t: int) -> bytes:
        return jpeg_strip(index, t) if index == 3 else files.frame_message(index, t)

    report = inspect_svo2(write_svo2(tmp_path / "b.svo2", regular_times(5), frame=mixed))
    assert report.footers is None
    assert report.problems == [
        "1 of 5 video frames lack the 8-byte prefix and 56-byte footer the others have"
    ]


def test_a_footer_that_disagrees_with_its_prefix(tmp_path: Path) -> None:
    def liar(index: int, t: int) -> bytes:
        data = bytearray(files.frame_message(index, t))
        data[-56 + 0x20] += 1  # the footer's payload_size
        return bytes(data)

    report = inspect_svo2(write_svo2(tmp_path / "s.svo2", regular_times(4), frame=liar))
    assert report.problems == ["4 frame footers disagree with their prefix on the payload size"]


# -- properties and the pure parts -----------------------------------------------------------


@given(
    steps_ns=st.lists(st.integers(min_value=-50_000_000, max_value=150_000_000), max_size=50),
    chunk_size=st.sampled_from([300, 5_000, 1 << 20]),
    compression=st.sampled_from([CompressionType.NONE, CompressionType.ZSTD]),
)
@CASES
def test_any_frame_times_round_trip(
    steps_ns: list[int], chunk_size: int, compression: CompressionType
) -> None:
    times = [files.T0_NS]
    for step in steps_ns:
        times.append(times[-1] + step)
    with tempfile.TemporaryDirectory() as tmp:
        path = write_svo2(Path(tmp) / "s.svo2", times, chunk_size=chunk_size,
                          compression=compression)  # fmt: skip
        report = inspect_svo2(path)
    assert report.frame_log_times_ns.tolist() == times
    assert report.footers is not None and report.footers["timestamp"].tolist() == times
    assert report.timing.backwards_at == _expected_backwards(times)
    assert report.timing.duplicate_count == len(times) - len(set(times))
    intervals = np.diff(times)
    assert report.timing.gap_count == int(np.sum(intervals > 1.5 * round(1e9 / 30)))
    assert report.has_summary and not report.truncated


def test_analyse_timing_edges() -> None:
    empty = analyse_timing(np.zeros(0, np.int64), 30)
    assert (empty.gap_count, empty.largest_interval_at, empty.problems) == (0, None, [])
    one = analyse_timing(np.array([5], np.int64), 0)
    assert one.nominal_period_ns is None and one.problems == []
    same = analyse_timing(np.array([5, 5, 5], np.int64), 0)
    assert same.nominal_period_ns is None and same.duplicate_count == 2
    assert same.first_duplicate_at == 1


def test_inspecting_logs_one_line(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    path = write_svo2(tmp_path / "s.svo2", regular_times(3))
    with caplog.at_level(logging.INFO, logger="raiden_platform.conversion.readers.svo2_inspector"):
        inspect_svo2(path)
    assert [r.getMessage() for r in caplog.records] == [f"inspected {path}: 3 frames, 0 problems"]


def test_the_inspector_needs_neither_the_sdk_nor_the_database() -> None:
    code = (
        "import sys, raiden_platform.conversion.readers.svo2_inspector\n"
        "bad = [m for m in ('pyzed', 'sqlalchemy', 'prefect', 'boto3') if m in sys.modules]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
