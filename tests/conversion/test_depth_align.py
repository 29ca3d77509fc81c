"""DepthAligner: librealsense's projection math, geometry on synthetic planes, and rs.align."""

from __future__ import annotations

import math
from types import ModuleType, SimpleNamespace
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest

from raiden_platform.conversion.frames import Intrinsics
from raiden_platform.conversion.readers.depth_align import (
    DepthAligner,
    Extrinsics,
    deproject_pixels,
    project_points,
)
from raiden_platform.conversion.writers import depth_to_millimetres

COEFFS = (0.12, -0.25, 0.0015, -0.001, 0.08)
DEPTH = Intrinsics(640, 480, 385.3, 384.9, 321.2, 238.7, "brown_conrady")
COLOR = Intrinsics(640, 480, 605.4, 604.8, 318.4, 245.1, "inverse_brown_conrady", COEFFS)
COLOR_720 = Intrinsics(1280, 720, 910.2, 909.6, 641.2, 362.3, "inverse_brown_conrady", COEFFS)
PINHOLE = Intrinsics(640, 480, 600.0, 600.0, 320.0, 240.0)
#: Sub-pixel shifts keep footprint corners off the rounding boundaries: at 1 m this moves the
#: image by (30.3, 0.3) pixels in PINHOLE.
SHIFT = Extrinsics.identity().rotation, (0.0505, 0.0005, 0.0)


def _rotation(rx_deg: float, ry_deg: float, rz_deg: float) -> tuple[float, ...]:
    ax, ay, az = (math.radians(a) for a in (rx_deg, ry_deg, rz_deg))
    rx = np.array([[1, 0, 0], [0, math.cos(ax), -math.sin(ax)], [0, math.sin(ax), math.cos(ax)]])
    ry = np.array([[math.cos(ay), 0, math.sin(ay)], [0, 1, 0], [-math.sin(ay), 0, math.cos(ay)]])
    rz = np.array([[math.cos(az), -math.sin(az), 0], [math.sin(az), math.cos(az), 0], [0, 0, 1]])
    return tuple(float(v) for v in (rz @ ry @ rx).ravel())


EXTRINSICS = Extrinsics(_rotation(0.4, -0.7, 0.3), (0.025, -0.004, 0.003))


@pytest.fixture(scope="module")
def rs() -> ModuleType:
    return pytest.importorskip("pyrealsense2")


def _rs_intrinsics(rs: ModuleType, intrinsics: Intrinsics) -> Any:
    result = rs.intrinsics()
    result.width, result.height = intrinsics.width, intrinsics.height
    result.fx, result.fy, result.ppx, result.ppy = (
        intrinsics.fx, intrinsics.fy, intrinsics.ppx, intrinsics.ppy
    )  # fmt: skip
    result.model = getattr(rs.distortion, intrinsics.model.removeprefix("distortion."))
    result.coeffs = list(intrinsics.coeffs)
    return result


def _rs_extrinsics(rs: ModuleType, extrinsics: Extrinsics) -> Any:
    result = rs.extrinsics()
    result.rotation = [float(v) for v in extrinsics.matrix.T.ravel()]  # column-major in rs2
    result.translation = list(extrinsics.translation)
    return result


def _plane(z_mm: int, shape: tuple[int, int] = (480, 640)) -> npt.NDArray[np.uint16]:
    return np.full(shape, z_mm, dtype=np.uint16)


# --- librealsense's own math -------------------------------------------------------------


@pytest.mark.parametrize("model", ["none", "brown_conrady", "inverse_brown_conrady"])
def test_deprojection_matches_librealsense(rs: ModuleType, model: str) -> None:
    intrinsics = Intrinsics(640, 480, 605.4, 604.8, 318.4, 245.1, model, COEFFS)
    rng = np.random.default_rng(0)
    u, v = rng.uniform(-0.5, 639.5, 300), rng.uniform(-0.5, 479.5, 300)
    x, y = deproject_pixels(intrinsics, u, v)
    rs_intrinsics = _rs_intrinsics(rs, intrinsics)
    expected = np.array(
        [
            rs.rs2_deproject_pixel_to_point(rs_intrinsics, [a, b], 1.7)
            for a, b in zip(u, v, strict=True)
        ]
    )
    np.testing.assert_allclose(np.stack([x, y], axis=1) * 1.7, expected[:, :2], atol=2e-5)


@pytest.mark.parametrize(
    "model", ["none", "brown_conrady", "inverse_brown_conrady", "modified_brown_conrady"]
)
def test_projection_matches_librealsense(rs: ModuleType, model: str) -> None:
    # pyrealsense2 spells models "distortion.<name>"; both spellings are accepted.
    intrinsics = Intrinsics(640, 480, 605.4, 604.8, 318.4, 245.1, f"distortion.{model}", COEFFS)
    rng = np.random.default_rng(1)
    z = rng.uniform(0.3, 4.0, 300)
    points = np.stack([rng.uniform(-0.6, 0.6, 300) * z, rng.uniform(-0.45, 0.45, 300) * z, z], 1)
    rs_intrinsics = _rs_intrinsics(rs, intrinsics)
    expected = np.array([rs.rs2_project_point_to_pixel(rs_intrinsics, list(p)) for p in points])
    np.testing.assert_allclose(project_points(intrinsics, points), expected, atol=2e-3)


def test_extrinsics_from_realsense_transposes_column_major(rs: ModuleType) -> None:
    rs_extrinsics = _rs_extrinsics(rs, EXTRINSICS)
    extrinsics = Extrinsics.from_realsense(rs_extrinsics)
    np.testing.assert_allclose(extrinsics.rotation, EXTRINSICS.rotation, atol=1e-7)
    np.testing.assert_allclose(extrinsics.translation, EXTRINSICS.translation, atol=1e-7)
    point = np.array([0.3, -0.2, 1.4])
    expected = rs.rs2_transform_point_to_point(rs_extrinsics, list(point))
    moved = extrinsics.matrix @ point + np.array(extrinsics.translation)
    np.testing.assert_allclose(moved, expected, atol=1e-6)


def test_unregistered_extrinsics_are_identity() -> None:
    unregistered = SimpleNamespace(rotation=[0.0] * 9, translation=[0.0] * 3)
    extrinsics = Extrinsics.from_realsense(unregistered)
    assert extrinsics == Extrinsics.identity()
    assert extrinsics.is_identity()
    assert not EXTRINSICS.is_identity()


def test_extrinsics_reject_wrong_lengths() -> None:
    with pytest.raises(ValueError, match="9 rotation"):
        Extrinsics((1.0, 0.0, 0.0), (0.0, 0.0, 0.0))


def test_footprints_match_librealsense_per_pixel(rs: ModuleType) -> None:
    """Isolated depth pixels are painted on exactly the rectangle librealsense's align_images
    computes with rs2_deproject/transform/project for their two corners."""
    depth = Intrinsics(640, 480, 385.3, 384.9, 321.2, 238.7, "brown_conrady", COEFFS)
    raw = np.zeros((480, 640), np.uint16)
    # 23 px apart and 1-3.5 m deep, parallax (< 11 px) cannot make two footprints overlap.
    ys, xs = np.meshgrid(np.arange(6, 480, 23), np.arange(5, 640, 23), indexing="ij")
    rng = np.random.default_rng(2)
    raw[ys, xs] = rng.choice(np.arange(1000, 3500), ys.size, replace=False).reshape(ys.shape)
    aligned = DepthAligner(depth, COLOR, EXTRINSICS, 0.001).align(raw)

    rs_depth, rs_color = _rs_intrinsics(rs, depth), _rs_intrinsics(rs, COLOR)
    rs_extrinsics = _rs_extrinsics(rs, EXTRINSICS)

    def corner(x: float, y: float, z_m: float) -> list[float]:
        point = rs.rs2_deproject_pixel_to_point(rs_depth, [x, y], z_m)
        moved = rs.rs2_transform_point_to_point(rs_extrinsics, point)
        return [p + 0.5 for p in rs.rs2_project_point_to_pixel(rs_color, moved)]

    expected = np.zeros_like(aligned)
    compared = np.ones(aligned.shape, dtype=bool)
    visible = 0
    for y, x in zip(ys.ravel(), xs.ravel(), strict=True):
        z_m = raw[y, x] / 1000
        (u0, v0), (u1, v1) = corner(x - 0.5, y - 0.5, z_m), corner(x + 0.5, y + 0.5, z_m)
        # int() truncates toward zero like librealsense's cast; the image clips the rest.
        x0, y0, x1, y1 = max(int(u0), 0), max(int(v0), 0), min(int(u1), 639), min(int(v1), 479)
        if x1 < x0 or y1 < y0:
            continue  # outside the colour image
        visible += 1
        if min(abs(c - round(c)) for c in (u0, v0, u1, v1)) < 1e-3:
            # float32 evaluation order could round this corner either way
            compared[max(y0 - 1, 0) : y1 + 2, max(x0 - 1, 0) : x1 + 2] = False
        else:
            expected[y0 : y1 + 1, x0 : x1 + 1] = raw[y, x]
    assert compared.mean() > 0.99
    assert visible > 200
    assert np.count_nonzero(expected) > 3 * visible  # footprints are 2-3 px wide here
    np.testing.assert_array_equal(aligned[compared], expected[compared])


# --- geometry on synthetic scenes ----------------------------------------------------------


@pytest.mark.parametrize(("z_mm", "shift_px"), [(1000, 30), (2000, 15)])
def test_plane_lands_where_geometry_says(z_mm: int, shift_px: int) -> None:
    aligned = DepthAligner(PINHOLE, PINHOLE, Extrinsics(*SHIFT), 0.001).align(_plane(z_mm))
    # A 5.05 cm baseline moves a plane at z by fx * 0.0505 / z pixels.
    assert (aligned[:, :shift_px] == 0).all()
    assert (aligned[:, shift_px:] == z_mm).all()


def test_single_point_lands_on_its_projection() -> None:
    translation = (0.03, -0.01, 0.02)
    raw = np.zeros((480, 640), np.uint16)
    raw[150, 200] = 1250
    aligned = DepthAligner(PINHOLE, PINHOLE, Extrinsics(SHIFT[0], translation), 0.001).align(raw)
    x, y, z = (200 - 320) / 600 * 1.25, (150 - 240) / 600 * 1.25, 1.25
    u = 600 * (x + translation[0]) / (z + translation[2]) + 320
    v = 600 * (y + translation[1]) / (z + translation[2]) + 240
    rows, cols = np.nonzero(aligned)
    assert (aligned[rows, cols] == 1250).all()
    assert aligned[round(v), round(u)] == 1250
    assert np.abs(cols - u).max() <= 1.5 and np.abs(rows - v).max() <= 1.5


def test_fast_path_is_plain_unit_conversion() -> None:
    nearly = Intrinsics(640, 480, DEPTH.fx + 1e-7, DEPTH.fy, DEPTH.ppx, DEPTH.ppy, "none")
    aligner = DepthAligner(DEPTH, nearly, Extrinsics.identity(), 0.0001)
    raw = np.random.default_rng(3).integers(0, 65535, (480, 640), dtype=np.uint16)
    assert aligner.is_passthrough
    np.testing.assert_array_equal(aligner.align(raw), depth_to_millimetres(raw, 0.0001))
    assert not DepthAligner(DEPTH, DEPTH, EXTRINSICS, 0.001).is_passthrough
    assert not DepthAligner(DEPTH, COLOR, Extrinsics.identity(), 0.001).is_passthrough


def test_invalid_depth_stays_empty() -> None:
    raw = _plane(1000)
    raw[100:150, 100:150] = 0
    aligned = DepthAligner(PINHOLE, PINHOLE, Extrinsics(*SHIFT), 0.001).align(raw)
    # Depth column u paints colour columns u+30..u+31 and row v rows v..v+1.
    expected_empty = np.zeros_like(aligned, dtype=bool)
    expected_empty[:, :30] = True
    expected_empty[101:150, 131:180] = True
    np.testing.assert_array_equal(aligned == 0, expected_empty)
    assert (aligned[~expected_empty] == 1000).all()


def test_millimetres_are_rounded_not_truncated() -> None:
    raw = _plane(12346)  # 1234.6 mm at 0.1 mm units
    raw[:, 320:] = 12344  # 1234.4 mm
    aligned = DepthAligner(DEPTH, COLOR, EXTRINSICS, 0.0001).align(raw)
    assert set(np.unique(aligned).tolist()) <= {0, 1234, 1235}
    assert (aligned[200:280, 100:200] == 1235).all()
    assert (aligned[200:280, 440:540] == 1234).all()


@pytest.mark.parametrize("tx_m", [0.0505, -0.0505])
def test_collision_keeps_the_nearest(tx_m: float) -> None:
    raw = _plane(2000)
    raw[200:280, 300:340] = 500
    extrinsics = Extrinsics(SHIFT[0], (tx_m, 0.0005, 0.0))
    aligned = DepthAligner(PINHOLE, PINHOLE, extrinsics, 0.001).align(raw)
    # The near patch moves by 600 * tx / 0.5 = +-60.6 px, over background that moved 15 px.
    shift = math.floor(600 * tx_m / 0.5)
    near = aligned[200:281, 300 + shift : 341 + shift]
    assert (near == 500).all()
    background = np.ones_like(aligned, dtype=bool)
    background[200:281, 300 + shift : 341 + shift] = False
    assert set(np.unique(aligned[background]).tolist()) <= {0, 2000}


def test_upsampling_leaves_no_holes_in_a_plane() -> None:
    aligned = DepthAligner(DEPTH, COLOR_720, EXTRINSICS, 0.001).align(_plane(1500))
    assert aligned.shape == (720, 1280)
    assert (aligned == 1500).all()


def test_output_keeps_the_full_millimetre_range() -> None:
    raw = _plane(65535)
    raw[:, :320] = 1
    # A sub-pixel principal-point offset takes the general path without moving 1 mm points
    # out of sight, as a baseline would.
    offset = Intrinsics(640, 480, 600.0, 600.0, 320.3, 240.3)
    aligned = DepthAligner(PINHOLE, offset, Extrinsics.identity(), 0.001).align(raw)
    assert set(np.unique(aligned).tolist()) == {1, 65535}


def test_rejects_bad_input() -> None:
    aligner = DepthAligner(DEPTH, COLOR, EXTRINSICS, 0.001)
    with pytest.raises(ValueError, match="depth frame"):
        aligner.align(np.zeros((720, 1280), np.uint16))
    fisheye = Intrinsics(640, 480, 300.0, 300.0, 320.0, 240.0, "kannala_brandt4", COEFFS)
    with pytest.raises(ValueError, match="kannala_brandt4"):
        DepthAligner(DEPTH, fisheye, EXTRINSICS, 0.001)
    with pytest.raises(ValueError, match="units"):
        DepthAligner(DEPTH, COLOR, EXTRINSICS, 0.0)


# --- against rs.align on a software_device -------------------------------------------------


def _rs_align(
    rs: ModuleType,
    depth: Intrinsics,
    color: Intrinsics,
    extrinsics: Extrinsics,
    raw: npt.NDArray[np.uint16],
) -> npt.NDArray[np.uint16]:
    device = rs.software_device()
    depth_sensor, color_sensor = device.add_sensor("Depth"), device.add_sensor("Color")
    profiles = []
    for sensor, intrinsics, kind, fmt, bpp, uid in (
        (depth_sensor, depth, rs.stream.depth, rs.format.z16, 2, 0),
        (color_sensor, color, rs.stream.color, rs.format.rgb8, 3, 1),
    ):
        stream = rs.video_stream()
        stream.type, stream.index, stream.uid, stream.fps, stream.bpp, stream.fmt = (
            kind, 0, uid, 30, bpp, fmt
        )  # fmt: skip
        stream.width, stream.height = intrinsics.width, intrinsics.height
        stream.intrinsics = _rs_intrinsics(rs, intrinsics)
        profiles.append(sensor.add_video_stream(stream))
    depth_sensor.add_read_only_option(rs.option.depth_units, 0.001)
    profiles[0].register_extrinsics_to(profiles[1], _rs_extrinsics(rs, extrinsics))
    device.create_matcher(rs.matchers.default)
    syncer = rs.syncer()
    for sensor, profile in zip((depth_sensor, color_sensor), profiles, strict=True):
        sensor.open(profile)
    for sensor in (depth_sensor, color_sensor):
        sensor.start(syncer)
    pixels = (raw, np.zeros((color.height, color.width, 3), np.uint8))
    try:
        for number in range(10):  # the syncer may need a pair or two before it matches
            for sensor, profile, data, bpp in zip(
                (depth_sensor, color_sensor), profiles, pixels, (2, 3), strict=True
            ):
                frame = rs.software_video_frame()
                frame.pixels, frame.bpp, frame.stride = data, bpp, data.shape[1] * bpp
                frame.timestamp, frame.frame_number = number * 33.3, number
                frame.domain = rs.timestamp_domain.hardware_clock
                frame.profile = profile.as_video_stream_profile()
                if sensor is depth_sensor:
                    frame.depth_units = 0.001
                sensor.on_video_frame(frame)
            frames = syncer.wait_for_frames(2000)
            if frames.size() == 2:
                aligned = rs.align(rs.stream.color).process(frames).get_depth_frame()
                return np.asanyarray(aligned.get_data()).copy()
    finally:
        for sensor in (depth_sensor, color_sensor):
            sensor.stop()
            sensor.close()
    pytest.fail("the software_device never delivered a depth+colour frameset")


def test_matches_rs_align_on_a_software_device(rs: ModuleType) -> None:
    """x86 librealsense runs an SSE align that ignores this lens model and paints footprints
    only when upsampling, so compare there, without distortion."""
    depth = Intrinsics(640, 480, 385.3, 384.9, 321.2, 238.7, "brown_conrady")
    color = Intrinsics(1280, 720, 910.2, 909.6, 641.2, 362.3, "inverse_brown_conrady")
    raw = _plane(2000)
    raw[100:300, 200:400] = 800
    raw[350:420, 50:600] = 1300
    raw[20:60, 20:80] = 0
    ours = DepthAligner(depth, color, EXTRINSICS, 0.001).align(raw)
    np.testing.assert_array_equal(ours, _rs_align(rs, depth, color, EXTRINSICS, raw))

    rng = np.random.default_rng(4)
    noisy = raw + rng.integers(0, 20, raw.shape).astype(np.uint16)
    noisy[rng.random(raw.shape) < 0.05] = 0
    ours = DepthAligner(depth, color, EXTRINSICS, 0.001).align(noisy)
    # The SSE code rounds corners with _mm_cvtps_epi32, not a truncating cast: a few pixels
    # at depth edges may differ.
    assert (ours != _rs_align(rs, depth, color, EXTRINSICS, noisy)).mean() < 1e-3
