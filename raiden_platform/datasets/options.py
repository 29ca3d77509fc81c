"""How a release is exported: codecs, depth ranges, file sizes, the gap rule. Everything here
that changes the output goes into `parameters()`, which the content and export keys hash."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from raiden_platform.errors import DatasetError

RgbCodec = Literal["libsvtav1", "h264"]
DEPTH_CODES = 4095  # 12-bit codes, as LeRobot's depth videos
#: A depth range whose quantum is exactly 1 mm: code = millimetres.
DEFAULT_DEPTH_MAX_M = DEPTH_CODES / 1000.0


class ExportOptions(BaseModel):
    """The export parameters of a dataset (stored with it; `raiden dataset create` sets them)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    format: Literal["lerobot", "webdataset"] = "lerobot"
    # LeRobot's RGB defaults (RGBEncoderConfig): AV1 via SVT-AV1, yuv420p, GOP 2, CRF 30,
    # preset 12. H.264 (libx264) is the selectable alternative.
    vcodec: RgbCodec = "libsvtav1"
    pix_fmt: Literal["yuv420p"] = "yuv420p"
    crf: int = Field(default=30, ge=0, le=63)
    preset: int | None = None  # None: 12 for SVT-AV1 (LeRobot's), x264's default otherwise
    gop: int = Field(default=2, ge=1)
    encoder_threads: int | None = Field(default=None, ge=1)  # None: the codec decides
    depth: bool = True
    #: Per camera, the top of the declared depth range in metres (the bottom is 0, so "no
    #: return" stays 0 after the round trip). Default 4.095 m: one code per millimetre.
    depth_max_m: dict[str, float] = Field(default_factory=dict)
    data_files_size_in_mb: int = Field(default=100, ge=1)
    video_files_size_in_mb: int = Field(default=200, ge=1)
    chunks_size: int = Field(default=1000, ge=1)
    robot_type: str = "bimanual_yam"
    # WebDataset (rd shardify's options, §8.1 of the upstream study)
    past_steps: int = Field(default=1, ge=0)
    future_steps: int = Field(default=19, ge=0)
    stride: int = Field(default=3, ge=1)
    max_padding_left: int = Field(default=3, ge=0)
    max_padding_right: int = Field(default=15, ge=0)
    samples_per_shard: int = Field(default=100, ge=1)
    image_offsets: tuple[int, ...] = (-1, 0)
    jpeg_quality: int = Field(default=95, ge=1, le=100)
    seed: int = 0
    #: Every N-th sample (in the shuffled order) feeds stats.json (upstream's --stats-stride,
    #: whose default is 10; ours 1: every sample).
    stats_stride: int = Field(default=1, ge=1)
    #: (H, W) the JPEGs are resized to with Lanczos, aspect not kept (upstream's
    #: --resize-images, default 384x384 there); None: as stored.
    resize: tuple[int, int] | None = None
    #: `<key>.<camera>_t<k>.depth.png` beside each JPEG: the processed 16-bit millimetre PNG,
    #: full resolution (upstream's --use-depth).
    depth_png: bool = False
    #: Drop "still" samples: both grasp sites stay within this many metres of the anchor's
    #: position over the future steps (upstream's --filter-still-samples with
    #: --still-threshold, 0.05 there); None: keep them. More than 0: at 0 no sample is
    #: still, so it would filter nothing yet change the content key.
    still_threshold_m: float | None = Field(default=None, gt=0.0)

    @field_validator("depth_max_m")
    @classmethod
    def _positive(cls, value: dict[str, float]) -> dict[str, float]:
        for camera, metres in value.items():
            if not 0.0 < metres <= 65.535:
                raise ValueError(f"depth_max_m[{camera}] = {metres}: use 0 < metres <= 65.535")
        return value

    @property
    def rgb_preset(self) -> int | None:
        if self.preset is not None:
            return self.preset
        return 12 if self.vcodec == "libsvtav1" else None

    def depth_max_for(self, camera: str) -> float:
        return self.depth_max_m.get(camera, DEFAULT_DEPTH_MAX_M)

    @field_validator("resize")
    @classmethod
    def _size(cls, value: tuple[int, int] | None) -> tuple[int, int] | None:
        if value is not None and min(value) < 1:
            raise ValueError(f"resize {value}: height and width must be at least 1")
        return value

    def parameters(self) -> dict[str, Any]:
        """What changes the output (the keys hash it); encoder threads do not. Shard options
        added later are left out while they are off, so earlier content keys still hold."""
        values = self.model_dump(mode="json", exclude={"encoder_threads"})
        if self.format == "lerobot":
            for name in SHARD_OPTIONS:
                values.pop(name)
        for name, off in SHARD_OPTIONS_OFF.items():
            if values.get(name, off) == off:
                values.pop(name, None)
        return values


#: The options only WebDataset shards use.
SHARD_OPTIONS = (
    "past_steps",
    "future_steps",
    "stride",
    "samples_per_shard",
    "image_offsets",
    "jpeg_quality",
    "seed",
    "max_padding_left",
    "max_padding_right",
    "stats_stride",
    "resize",
    "depth_png",
    "still_threshold_m",
)
#: Shard options added after releases were built, and the value at which each changes nothing.
SHARD_OPTIONS_OFF: dict[str, Any] = {
    "stats_stride": 1,
    "resize": None,
    "depth_png": False,
    "still_threshold_m": None,
}


def parse_options(values: dict[str, Any]) -> ExportOptions:
    try:
        return ExportOptions.model_validate(values)
    except ValueError as exc:
        first = str(exc).splitlines()
        raise DatasetError(f"invalid export options: {' '.join(first[:3])}") from None
