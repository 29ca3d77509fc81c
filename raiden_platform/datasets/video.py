"""Video streams with PyAV: encoding an episode's frames, joining episodes' files without
re-encoding, and reading back what a file holds.

RGB: AV1 by SVT-AV1 (LeRobot's default) or H.264 by x264, yuv420p. Depth: HEVC by x265 in
`gray12le`, lossless, holding 12-bit codes (LeRobot's depth video convention) of a linear
range [0, depth_max]: code = millimetres / quantum, so 0 ("no return") stays 0, and a valid
reading below half a quantum is raised to one quantum rather than becoming invalid.
"""

from __future__ import annotations

import os
from collections.abc import Generator
from contextlib import closing
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

import av
import numpy as np
import numpy.typing as npt

from raiden_platform.datasets.options import DEPTH_CODES, ExportOptions
from raiden_platform.errors import DatasetError

# SVT-AV1 prints a banner per encoder on stderr unless told otherwise (1 = errors only).
os.environ.setdefault("SVT_LOG", "1")

ENCODERS = {"libsvtav1": "libsvtav1", "h264": "libx264", "hevc": "libx265"}
DEPTH_CODEC = "hevc"
DEPTH_PIX_FMT = "gray12le"


def require_encoder(codec: str) -> str:
    """The libav encoder for `codec`, or DatasetError when this PyAV build lacks it."""
    name = ENCODERS.get(codec, codec)
    try:
        av.codec.Codec(name, "w")
    except Exception:
        raise DatasetError(
            f"this PyAV {av.__version__} has no {name!r} encoder (codec {codec!r}); choose "
            "another with --vcodec (libsvtav1, h264) or install a PyAV that has it"
        ) from None
    return name


@dataclass(frozen=True)
class StreamSettings:
    codec: str  # libsvtav1, h264, hevc
    pix_fmt: str
    options: dict[str, str]
    info: dict[str, Any]  # the encoder fields LeRobot records as `video.<field>`

    @classmethod
    def rgb(cls, options: ExportOptions) -> StreamSettings:
        codec_options = {"g": str(options.gop), "crf": str(options.crf)}
        preset = options.rgb_preset
        if preset is not None:
            codec_options["preset"] = str(preset)
        if options.encoder_threads is not None:
            if options.vcodec == "libsvtav1":
                codec_options["svtav1-params"] = f"lp={options.encoder_threads}"
            else:
                codec_options["threads"] = str(options.encoder_threads)
        info: dict[str, Any] = {
            "video.g": options.gop,
            "video.crf": options.crf,
            "video.preset": preset,
            "video.fast_decode": 0,
            "video.video_backend": "pyav",
            "video.extra_options": {},
        }
        return cls(options.vcodec, options.pix_fmt, codec_options, info)

    @classmethod
    def depth(cls, options: ExportOptions, depth_max_m: float) -> StreamSettings:
        params = "lossless=1:log-level=error"
        if options.encoder_threads is not None:
            params += f":pools={options.encoder_threads}"
        info = {
            "video.g": options.gop,
            "video.crf": None,
            "video.preset": None,
            "video.fast_decode": 0,
            "video.video_backend": "pyav",
            "video.extra_options": {"x265-params": "lossless=1"},
            "video.depth_min": 0.0,
            "video.depth_max": depth_max_m,
            "video.shift": 0.0,
            "video.use_log": False,
            "is_depth_map": True,
            "depth_unit": "mm",
        }
        return cls(DEPTH_CODEC, DEPTH_PIX_FMT, {"g": str(options.gop), "x265-params": params}, info)


def depth_quantum_mm(depth_max_m: float) -> float:
    return depth_max_m * 1000.0 / DEPTH_CODES


def depth_codes(depth_mm: npt.NDArray[np.uint16], depth_max_m: float) -> npt.NDArray[np.uint16]:
    """Millimetres to 12-bit codes of the range [0, depth_max_m]; 0 stays 0."""
    if depth_max_m == DEPTH_CODES / 1000.0:  # one code per millimetre: no arithmetic needed
        clipped: npt.NDArray[np.uint16] = np.minimum(depth_mm, DEPTH_CODES).astype(np.uint16)
        return clipped
    codes = np.rint(depth_mm.astype(np.float64) / depth_quantum_mm(depth_max_m))
    codes = np.clip(codes, 1, DEPTH_CODES)
    out: npt.NDArray[np.uint16] = np.where(depth_mm == 0, 0, codes).astype(np.uint16)
    return out


def codes_to_mm(codes: npt.NDArray[np.uint16], depth_max_m: float) -> npt.NDArray[np.uint16]:
    """What LeRobot's linear dequantisation gives, in millimetres (rounded)."""
    metres = codes.astype(np.float32) * np.float32(depth_max_m / DEPTH_CODES)
    out: npt.NDArray[np.uint16] = np.rint(metres * 1000.0).clip(0, 65535).astype(np.uint16)
    return out


class StreamWriter:
    """One MP4 with one video stream, frames added one at a time at `fps`."""

    def __init__(
        self, path: Path, settings: StreamSettings, fps: int, width: int, height: int
    ) -> None:
        encoder = require_encoder(settings.codec)
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self.gray = settings.pix_fmt == DEPTH_PIX_FMT
        self.frames = 0
        self._container = av.open(str(path), "w")
        try:
            stream: Any = self._container.add_stream(encoder, fps, options=settings.options)
            stream.pix_fmt = settings.pix_fmt
            stream.width, stream.height = width, height
            self._stream = stream
        except Exception:
            self._container.close()
            raise

    def add_bgr(self, image: npt.NDArray[np.uint8]) -> None:
        self._encode(av.VideoFrame.from_ndarray(image, format="bgr24"))

    def add_codes(self, codes: npt.NDArray[np.uint16]) -> None:
        self._encode(av.VideoFrame.from_ndarray(codes, format=DEPTH_PIX_FMT))

    def _encode(self, frame: av.VideoFrame) -> None:
        for packet in self._stream.encode(frame):
            self._container.mux(packet)
        self.frames += 1

    def close(self) -> None:
        for packet in self._stream.encode(None):
            self._container.mux(packet)
        self._container.close()

    def abort(self) -> None:
        self._container.close()
        self.path.unlink(missing_ok=True)


@dataclass(frozen=True)
class StreamInfo:
    codec: str  # canonical: av1, h264, hevc
    pix_fmt: str
    width: int
    height: int
    fps: int
    duration_s: float
    time_base: Fraction

    def lerobot_info(self) -> dict[str, Any]:
        """The stream-derived part of a video feature's `info` (as LeRobot probes it)."""
        channels = 1 if self.pix_fmt.startswith("gray") else 3
        return {
            "video.height": self.height,
            "video.width": self.width,
            "video.codec": self.codec,
            "video.pix_fmt": self.pix_fmt,
            "video.fps": self.fps,
            "video.channels": channels,
            "has_audio": False,
        }


def probe(path: Path) -> StreamInfo:
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        base = stream.time_base or Fraction(1, 1)
        duration = (
            float(stream.duration * base)
            if stream.duration is not None
            else float((container.duration or 0) / av.time_base)
        )
        return StreamInfo(
            stream.codec_context.codec.canonical_name or stream.codec_context.name,
            str(stream.pix_fmt),
            int(stream.width),
            int(stream.height),
            int(stream.base_rate or stream.average_rate or 0),
            duration,
            Fraction(base),
        )


def concatenate(inputs: list[Path], output: Path) -> list[float]:
    """Join MP4s of one codec and size into `output` by copying packets (no re-encoding);
    returns each input's start time in the output, in seconds."""
    starts: list[float] = []
    output.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(output), "w", options={"movflags": "faststart"}) as out:
        target: Any = None
        offset = 0
        for path in inputs:
            with av.open(str(path)) as source:
                stream = source.streams.video[0]
                if target is None:
                    target = out.add_stream_from_template(stream, opaque=True)
                    target.time_base = stream.time_base
                elif stream.time_base != target.time_base:
                    raise DatasetError(
                        f"{path}: time base {stream.time_base} differs from "
                        f"{target.time_base}; cannot join without re-encoding"
                    )
                starts.append(float(offset * (stream.time_base or 1)))
                for packet in source.demux(stream):
                    if packet.dts is None:
                        continue
                    packet.pts = (packet.pts or 0) + offset
                    packet.dts += offset
                    packet.stream = target
                    out.mux(packet)
                if stream.duration is None:
                    raise DatasetError(f"{path}: the video has no duration")
                offset += int(stream.duration)
    return starts


def decoded_pts(path: Path) -> tuple[list[float], Fraction]:
    """The presentation time (seconds) of every frame the file decodes to, in order."""
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"  # frame and slice threads: decoding is most of the check
        base = Fraction(stream.time_base or 1)
        return [float(f.pts * base) for f in container.decode(stream) if f.pts is not None], base


def packet_pts(path: Path) -> list[float]:
    """The presentation time (seconds) of every packet of the file's video stream, sorted,
    read by demuxing alone (no decoding: cheap even for a large file). Each packet of our
    streams is one shown frame, so this counts frames as decoding does."""
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        base = Fraction(stream.time_base or 1)
        times = [
            float(p.pts * base) for p in container.demux(stream) if p.pts is not None and p.size
        ]
    return sorted(times)


def frames_from(path: Path, begin: float) -> Generator[tuple[float, av.VideoFrame]]:
    """(presentation time in seconds, frame) of every frame decoded from the key frame at or
    before `begin` on, in order: the caller stops when it has what it wants (and closes the
    iterator, which closes the file)."""
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"  # frame and slice threads: decoding is most of the check
        base = Fraction(stream.time_base or 1)
        container.seek(max(0, int(begin / base) - 1), stream=stream, backward=True)
        for frame in container.decode(stream):
            if frame.pts is not None:
                yield float(frame.pts * base), frame


def decoded_pts_between(path: Path, begin: float, end: float, tolerance: float) -> list[float]:
    """The presentation times of the frames decoded in [begin, end) (within `tolerance`),
    decoding from the key frame at or before `begin` up to `end`, not the whole file."""
    out: list[float] = []
    with closing(frames_from(path, begin)) as frames:
        for at, _ in frames:
            if at >= end - tolerance:
                break
            if at >= begin - tolerance:
                out.append(at)
    return out
