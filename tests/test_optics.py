"""`Intrinsics.from_zed`: the one mapping of the ZED SDK's left camera, used by the live driver
and by the recording reader, which used to disagree on zero distortion."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

import pytest

from raiden_platform.optics import Intrinsics
from tests.fixtures.pyzed_fake import fake_pyzed

SERIAL = 38486288


@pytest.fixture
def sl(monkeypatch: pytest.MonkeyPatch) -> Iterator[ModuleType]:
    yield from fake_pyzed(monkeypatch, SERIAL)


def _left(sl: ModuleType, disto: list[float]) -> object:
    return sl.CameraParameters(fx=700.0, fy=701.0, cx=639.5, cy=359.5, disto=disto,
                               image_size=sl.Resolution(1280, 720))  # fmt: skip


@pytest.mark.parametrize(
    ("disto", "model", "coeffs"),
    [
        ([0.0] * 12, "none", (0.0,) * 5),  # rectified images: what both sides see
        ([0.1, -0.2, 0.001, 0.002, 0.03] + [0.0] * 7, "brown_conrady",
         (0.1, -0.2, 0.001, 0.002, 0.03)),
        ([0.1, -0.2, 0.0, 0.0, 0.03, 0.5] + [0.0] * 6, "opencv_rational_thin_prism",
         (0.1, -0.2, 0.0, 0.0, 0.03, 0.5) + (0.0,) * 6),
    ],
)  # fmt: skip
def test_from_zed_names_the_model_the_coefficients_need(
    sl: ModuleType, disto: list[float], model: str, coeffs: tuple[float, ...]
) -> None:
    intrinsics = Intrinsics.from_zed(_left(sl, disto))
    assert intrinsics == Intrinsics(1280, 720, 700.0, 701.0, 639.5, 359.5, model, coeffs)


def test_the_driver_and_the_reader_describe_a_recording_alike(
    sl: ModuleType, tmp_path: Path
) -> None:
    from raiden_platform.conversion.readers.zed_reader import ZedReader
    from raiden_platform.devices.zed import ZedCamera

    path = tmp_path / "scene.svo2"
    with ZedCamera("scene", serial=SERIAL, fps=60) as camera:
        live = camera.intrinsics()
        camera.start_recording(path)
        for _ in range(3):
            camera.grab()
        camera.stop_recording()
    with ZedReader(path) as reader:
        read = reader.info.color
    assert live == read and live.model == "none"
