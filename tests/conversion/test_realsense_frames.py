"""RealSenseReader on a ROS1 `.bag` recorded by pyrealsense2 2.56.5 (tests/fixtures/old_bag):
colour and depth both come from the SDK's playback, paired, depth in millimetres."""

from __future__ import annotations

import numpy as np
import pytest

from raiden_platform.conversion.readers.realsense_frames import RealSenseReader
from raiden_platform.optics import Intrinsics
from tests.fixtures.realsense_bag import OLD_BAG, old_bag_sidecar, sha256_of

pytest.importorskip("pyrealsense2")


def test_a_bag_from_sdk_2_56_reads_as_recorded() -> None:
    sidecar = old_bag_sidecar()
    expected = sidecar["frames"]
    recorded = sidecar["intrinsics"]["color"]
    with RealSenseReader(OLD_BAG) as reader:
        info = reader.info
        frames = list(reader.frames())
        assert reader.unpaired_color == 0 and reader.unpaired_depth == 0
    assert (info.model, info.serial, info.fps) == (sidecar["model"], sidecar["serial"], 30.0)
    assert info.clock == "hardware" and info.has_depth
    assert info.expected_frames == len(expected)  # counted from the bag's index
    assert info.extra == {"depth_units_m": 0.001, "timestamp_domain": "hardware_clock"}
    assert info.color == Intrinsics(**{**recorded, "coeffs": tuple(recorded["coeffs"])})
    assert sidecar["intrinsics"]["depth"] == recorded  # so depth maps onto colour one to one

    assert [f.frame_number for f in frames] == [e["frame_number"] for e in expected]
    assert [f.timestamp_ns for f in frames] == [e["timestamp_ns"] for e in expected]
    assert [sha256_of(f.color) for f in frames] == [e["color_sha256"] for e in expected]
    assert all(f.color_png is None for f in frames)  # decoded: a .bag stores raw pixels
    # Depth units are 0.001 m, so millimetres are the recorded values themselves.
    depths = [f.depth_mm for f in frames]
    assert all(d is not None and d.dtype == np.uint16 for d in depths)
    assert [sha256_of(d) for d in depths] == [e["depth_sha256"] for e in expected]  # type: ignore[arg-type]
    first = frames[0].depth_mm
    assert first is not None and first[0, 0] == 0 and first.min() == 0 and first.max() < 3400


def test_closing_early_stops_the_bag_playback() -> None:
    with RealSenseReader(OLD_BAG) as reader:
        frames = reader.frames()
        assert next(frames).frame_number == old_bag_sidecar()["frames"][0]["frame_number"]
    with RealSenseReader(OLD_BAG) as again:  # the file plays again from the start
        assert len(list(again.frames())) == len(old_bag_sidecar()["frames"])
