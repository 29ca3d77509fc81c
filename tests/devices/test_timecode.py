from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from raiden_platform.devices.sim.scene import ArmScene
from raiden_platform.devices.timecode import BLOCK_PX, CODE_BITS, read_timecode, stamp_timecode

INT63 = st.integers(min_value=0, max_value=2**63 - 1)


def _scene_image(width: int = 640, height: int = 480) -> np.ndarray:
    color, _ = ArmScene(width, height, seed=3).render(np.linspace(-0.5, 0.5, 14))
    return color


@given(value=INT63)
def test_round_trip(value: int) -> None:
    image = np.zeros((480, 640, 3), np.uint8)
    stamp_timecode(image, value)
    assert read_timecode(image) == value


@settings(max_examples=25, deadline=None)
@given(value=INT63)
def test_survives_jpeg_quality_80(value: int) -> None:
    image = _scene_image()
    stamp_timecode(image, value)
    ok, encoded = cv2.imencode(".jpg", image[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 80])
    assert ok
    decoded = cv2.imdecode(encoded, cv2.IMREAD_COLOR)
    assert decoded is not None
    rgb = np.ascontiguousarray(decoded[..., ::-1], dtype=np.uint8)
    assert not np.array_equal(rgb, image)  # the codec really was lossy
    assert read_timecode(rgb) == value


@pytest.mark.parametrize(("width", "height"), [(320, 240), (64, 96), (1280, 720)])
def test_wraps_onto_more_rows_in_narrow_images(width: int, height: int) -> None:
    image = np.full((height, width, 3), 200, np.uint8)
    stamp_timecode(image, 1_797_000_000_123_456_789)
    assert read_timecode(image) == 1_797_000_000_123_456_789
    rows = -(-CODE_BITS // (width // BLOCK_PX))
    assert (image[rows * BLOCK_PX :] == 200).all()  # nothing below the code is touched


def test_absent_code_reads_as_none() -> None:
    assert read_timecode(_scene_image()) is None
    assert read_timecode(np.zeros((480, 640, 3), np.uint8)) is None
    assert read_timecode(np.full((480, 640, 3), 255, np.uint8)) is None
    noise = np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    assert read_timecode(noise) is None
    assert read_timecode(np.zeros((4, 640, 3), np.uint8)) is None  # too small to hold one


def test_a_flipped_block_is_detected() -> None:
    image = np.zeros((480, 640, 3), np.uint8)
    stamp_timecode(image, 123_456_789)
    for block in (0, 20, CODE_BITS - 1):  # start pattern, value, checksum
        damaged = image.copy()
        x = block * BLOCK_PX
        damaged[:BLOCK_PX, x : x + BLOCK_PX] = 255 - damaged[:BLOCK_PX, x : x + BLOCK_PX]
        assert read_timecode(damaged) is None


def test_rejects_values_it_cannot_hold() -> None:
    image = np.zeros((480, 640, 3), np.uint8)
    with pytest.raises(ValueError, match="2\\*\\*63"):
        stamp_timecode(image, -1)
    with pytest.raises(ValueError, match="2\\*\\*63"):
        stamp_timecode(image, 2**63)
    with pytest.raises(ValueError, match="too small"):
        stamp_timecode(np.zeros((4, 640, 3), np.uint8), 1)
