from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from raiden_platform.conversion.writers import (
    check_png_chunks,
    decode_png,
    depth_to_millimetres,
    encode_png,
    png_rgb_size,
)


@given(arrays(np.uint8, (12, 16, 3)))
def test_colour_png_is_lossless(image: np.ndarray) -> None:
    assert np.array_equal(decode_png(encode_png(image, rgb=True), rgb=True), image)


@given(arrays(np.uint16, (9, 7)))
def test_depth_png_is_lossless(depth: np.ndarray) -> None:
    assert np.array_equal(decode_png(encode_png(depth, rgb=False), rgb=False), depth)


def test_depth_is_rounded_not_truncated_and_invalid_is_zero() -> None:
    raw = np.array([[1499.6, 1500.4, 0, -3], [np.nan, np.inf, 70_000, 2.5]])
    mm = depth_to_millimetres(raw, units_m=0.001)
    assert mm.tolist() == [[1500, 1500, 0, 0], [0, 0, 0, 2]]  # 2.5 rounds half to even
    assert depth_to_millimetres(np.array([1000]), units_m=0.0001).tolist() == [100]


@given(arrays(np.uint8, (8, 8, 3)), st.integers(0, 9))
def test_every_compression_level_is_lossless(image: np.ndarray, level: int) -> None:
    encoded = encode_png(image, rgb=True, compression=level)
    assert np.array_equal(decode_png(encoded, rgb=True), image)


def test_png_inspection_reads_the_header_and_checks_every_chunk() -> None:
    color = encode_png(np.full((6, 10, 3), 7, np.uint8), rgb=True)
    depth = encode_png(np.full((6, 10), 700, np.uint16), rgb=False)
    assert png_rgb_size(color) == (6, 10)
    assert png_rgb_size(depth) is None  # 16-bit grey is not a colour frame
    check_png_chunks(color)
    check_png_chunks(depth)
    flipped = bytearray(color)
    flipped[40] ^= 1
    with pytest.raises(ValueError, match="CRC"):
        check_png_chunks(bytes(flipped))
    with pytest.raises(ValueError, match=r"cut short|past the end"):
        check_png_chunks(color[:-6])
    with pytest.raises(ValueError, match="not a PNG"):
        check_png_chunks(b"GIF89a")
