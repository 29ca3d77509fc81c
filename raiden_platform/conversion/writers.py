"""Frame writers: lossless PNG colour and 16-bit depth in millimetres.

Depth becomes uint16 millimetres, rounded (not truncated), 0 where invalid (no return, NaN,
or beyond 65.535 m). PNG: zlib level 1, RLE strategy, SUB filter, chosen by measuring
(docs/benchmarks.md has the table): on noisy camera frames about 2x faster than OpenCV's
level 1 default and 15 % smaller. cv2 releases the GIL while encoding, so a thread pool uses
every core.
"""

from __future__ import annotations

import struct
import zlib

import cv2
import numpy as np
import numpy.typing as npt

DEFAULT_PNG_COMPRESSION = 1
UINT16_MAX = 65535
MILLIMETRE = 0.001


def depth_to_millimetres(depth: npt.NDArray[np.generic], units_m: float) -> npt.NDArray[np.uint16]:
    """Raw depth in `units_m` metres per unit to uint16 millimetres, rounded; 0 = invalid."""
    if depth.dtype == np.uint16 and units_m == MILLIMETRE:
        return depth.view(np.uint16)  # already millimetres (the D400 default): nothing to do
    millimetres = np.asarray(depth, dtype=np.float64) * (units_m * 1000.0)
    valid = np.isfinite(millimetres) & (millimetres > 0) & (millimetres <= UINT16_MAX)
    return np.where(valid, np.rint(millimetres), 0).astype(np.uint16)


def png_params(compression: int = DEFAULT_PNG_COMPRESSION) -> list[int]:
    """zlib level `compression` with the RLE strategy and the SUB filter: measured fastest
    among the small outputs on clean and on noisy frames alike (bench/conversion_bench.py)."""
    return [cv2.IMWRITE_PNG_COMPRESSION, compression,
            cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE,
            cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB]  # fmt: skip


def encode_png(image: npt.NDArray[np.generic], *, rgb: bool,
               compression: int = DEFAULT_PNG_COMPRESSION) -> bytes:  # fmt: skip
    # cv2 wants BGR; cvtColor swaps in SIMD without the GIL (a numpy [..., ::-1] copy: 1 ms).
    array = np.ascontiguousarray(image)  # a no-op for the usual contiguous frame
    if rgb:
        array = cv2.cvtColor(array, cv2.COLOR_RGB2BGR)
    ok, encoded = cv2.imencode(".png", array, png_params(compression))
    if not ok:
        raise ValueError(f"PNG encoding failed for an image of shape {image.shape}")
    return bytes(encoded)


def decode_png(data: bytes, *, rgb: bool) -> npt.NDArray[np.generic]:
    image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ValueError("not a PNG image")
    return image[..., ::-1] if rgb and image.ndim == 3 else image


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_GREY, _RGB = 0, 2  # PNG colour types: greyscale, and truecolour without alpha


def _png_size(data: bytes, bit_depth: int, colour_type: int) -> tuple[int, int] | None:
    if len(data) < 33 or not data.startswith(_PNG_SIGNATURE) or data[12:16] != b"IHDR":
        return None
    width, height = struct.unpack(">II", data[16:24])
    if (data[24], data[25]) != (bit_depth, colour_type):
        return None
    return height, width


def png_rgb_size(data: bytes) -> tuple[int, int] | None:
    """(height, width) when `data` starts like an 8-bit RGB PNG (our colour output format),
    else None. Reads only the IHDR header."""
    return _png_size(data, 8, _RGB)


def png_depth_size(data: bytes) -> tuple[int, int] | None:
    """(height, width) when `data` starts like a 16-bit greyscale PNG (our depth output
    format), else None. Reads only the IHDR header."""
    return _png_size(data, 16, _GREY)


def check_png_chunks(data: bytes) -> None:
    """Raise ValueError unless every chunk of the PNG is whole and its CRC matches, from IHDR
    to IEND: a copied PNG is then exactly the bytes its encoder wrote. Costs a CRC pass (a
    fraction of a millisecond per frame), far less than decoding."""
    view = memoryview(data)
    if not data.startswith(_PNG_SIGNATURE):
        raise ValueError("not a PNG image")
    offset, first = len(_PNG_SIGNATURE), True
    while True:
        if offset + 12 > len(data):
            raise ValueError(f"PNG cut short at byte {offset} of {len(data)}")
        (length,) = struct.unpack_from(">I", data, offset)
        kind = bytes(view[offset + 4 : offset + 8])
        end = offset + 12 + length
        if end > len(data):
            raise ValueError(f"PNG chunk {kind!r} at byte {offset} runs past the end")
        (crc,) = struct.unpack_from(">I", data, end - 4)
        if zlib.crc32(view[offset + 4 : end - 4]) != crc:
            raise ValueError(f"PNG chunk {kind!r} at byte {offset} fails its CRC")
        if first and kind != b"IHDR":
            raise ValueError("PNG does not start with IHDR")
        first, offset = False, end
        if kind == b"IEND":
            return
