"""Frame writers: lossless PNG colour and 16-bit depth in millimetres.

Depth becomes uint16 millimetres, rounded (not truncated), 0 where invalid (no return, NaN,
or beyond 65.535 m). PNG: zlib level 1, RLE strategy, SUB filter, chosen by measuring (the
README has the table): on noisy camera frames about 2x faster than OpenCV's level 1 default
and 15 % smaller. cv2 releases the GIL while encoding, so a thread pool uses every core.
"""

from __future__ import annotations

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
