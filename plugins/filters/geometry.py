"""Geometry and polarity stages: region of interest, polarity select, bit-shift subsampling."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import model_validator

from evsort.inspection.errors import ConfigError, FormatError
from evsort.inspection.events import Events
from evsort.inspection.packets import Packet
from evsort.inspection.stages import Field, FilterStage, StageConfig, StreamContext

from ._compact import OutputColumns, filter_by_pixel, filter_by_polarity

__all__ = ["RegionOfInterest", "PolaritySelect", "BitShiftSubsample", "load_mask_image", "subsampled_size"]


def load_mask_image(path) -> np.ndarray:
    """A region mask as a boolean ``(height, width)`` image: non-zero pixels are inside.

    ``.npy`` files hold a 2-D array; image files (PNG, BMP, TIFF…) are read with
    Pillow and converted to grey first, so black is outside and anything brighter inside.
    """
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"mask image not found: {path}")
    if path.suffix.lower() == ".npy":
        try:
            img = np.load(path, allow_pickle=False)
        except (ValueError, OSError) as e:
            raise FormatError(path, f"not a NumPy array file: {e}") from None
    else:
        try:
            from PIL import Image, UnidentifiedImageError
        except ImportError:  # pragma: no cover - Pillow is a dependency
            raise ConfigError("reading image masks needs Pillow (pip install pillow); or give a .npy mask") from None
        try:
            with Image.open(path) as im:
                img = np.asarray(im.convert("L"))
        except (UnidentifiedImageError, OSError) as e:
            raise FormatError(path, f"not a readable image: {e}") from None
    if img.ndim != 2:
        raise FormatError(path, f"a mask must be a 2-D (height, width) image, got shape {img.shape}")
    return img != 0


# --- region of interest --------------------------------------------------------------------


class RoiConfig(StageConfig):
    x0: int | None = Field(
        None, ge=0, le=65535, description="Rectangle: first column (inclusive).", json_schema_extra={"unit": "px"}
    )
    y0: int | None = Field(
        None, ge=0, le=65535, description="Rectangle: first row (inclusive).", json_schema_extra={"unit": "px"}
    )
    x1: int | None = Field(
        None, ge=0, le=65535, description="Rectangle: last column (inclusive).", json_schema_extra={"unit": "px"}
    )
    y1: int | None = Field(
        None, ge=0, le=65535, description="Rectangle: last row (inclusive).", json_schema_extra={"unit": "px"}
    )
    mask: str | None = Field(None, description="Mask image (PNG or NPY, sensor-sized): non-zero pixels are the region.",
                             json_schema_extra={"path": True})
    keep: Literal["inside", "outside"] = Field("inside", description="Keep the events inside or outside the region.")

    @model_validator(mode="after")
    def _one_region(self):
        rect = [self.x0, self.y0, self.x1, self.y1]
        n_rect = sum(v is not None for v in rect)
        if self.mask is not None and n_rect:
            raise ValueError("give either a rectangle (x0, y0, x1, y1) or a mask image, not both")
        if self.mask is None and n_rect != 4:
            raise ValueError("give a rectangle as all of x0, y0, x1, y1 (inclusive), or a mask image")
        if n_rect == 4 and (self.x1 < self.x0 or self.y1 < self.y0):
            raise ValueError(f"empty rectangle: x {self.x0}..{self.x1}, y {self.y0}..{self.y1} (bounds are inclusive)")
        return self


class RegionOfInterest(FilterStage):
    """Keeps the events inside (or outside) a rectangle or a mask image.

    A rectangle's bounds are inclusive (``x0 <= x <= x1``); the parts of it beyond
    the sensor are ignored, a rectangle wholly off the sensor is an error. A mask
    image must have the sensor's size.
    """

    name = "roi"
    summary = "Region of interest: keep events inside/outside a rectangle (x0,y0,x1,y1 inclusive) or a mask image."
    Config = RoiConfig

    def __init__(self, config=None, **overrides):
        super().__init__(config, **overrides)
        self._region: np.ndarray | None = None
        self._size = None
        self._out = OutputColumns()

    def region(self, width: int, height: int) -> np.ndarray:
        """The region as a boolean ``(height, width)`` image."""
        c = self.config
        if c.mask is not None:
            img = load_mask_image(c.mask)
            if img.shape != (height, width):
                raise ConfigError(
                    f"{self.name}: mask {c.mask} is {img.shape[1]}x{img.shape[0]}, the sensor is {width}x{height}"
                )
            return img
        if c.x0 >= width or c.y0 >= height:
            raise ConfigError(
                f"{self.name}: rectangle x {c.x0}..{c.x1}, y {c.y0}..{c.y1} lies outside the {width}x{height} sensor"
            )
        img = np.zeros((height, width), bool)
        img[c.y0 : c.y1 + 1, c.x0 : c.x1 + 1] = True
        return img

    def _build(self, width: int, height: int) -> None:
        self._region = np.ascontiguousarray(self.region(width, height).reshape(-1).view(np.uint8))
        self._size = (width, height)

    def setup(self, context: StreamContext) -> None:
        super().setup(context)
        self._build(context.width, context.height)

    def on_config_changed(self) -> None:
        self._region = None

    def process(self, packet: Packet) -> Packet:
        ev = packet.events
        if self._region is None or self._size != ev.sensor_size:
            self._build(ev.width, ev.height)
        if len(ev) == 0:
            return packet
        out = self._out
        at = out.reserve(len(ev))
        m = filter_by_pixel(ev.t, ev.x, ev.y, ev.p, self._region, ev.width, self.config.keep == "inside",
                            out.buf, at)
        return packet.with_events(out.events(at, m, ev.width, ev.height))


# --- polarity ------------------------------------------------------------------------------


class PolarityConfig(StageConfig):
    keep: Literal["on", "off", "both"] = Field("on", description="Which polarity passes: on (+1), off (-1) or both.")


class PolaritySelect(FilterStage):
    """Keeps ON events, OFF events, or both."""

    name = "polarity"
    summary = "Polarity select: keep ON (+1), OFF (-1) or both."
    Config = PolarityConfig

    def __init__(self, config=None, **overrides):
        super().__init__(config, **overrides)
        self._out = OutputColumns()

    def process(self, packet: Packet) -> Packet:
        ev = packet.events
        if self.config.keep == "both" or len(ev) == 0:
            return packet
        out = self._out
        at = out.reserve(len(ev))
        m = filter_by_polarity(ev.t, ev.x, ev.y, ev.p, np.int8(1 if self.config.keep == "on" else -1),
                               out.buf, at)
        return packet.with_events(out.events(at, m, ev.width, ev.height))


# --- bit-shift subsampling -------------------------------------------------------------------


def subsampled_size(width: int, height: int, shift: int) -> tuple[int, int]:
    """Sensor size after ``x >> shift, y >> shift``: ``ceil(w / 2**shift)`` × ``ceil(h / 2**shift)``."""
    s = (1 << shift) - 1
    return (width + s) >> shift, (height + s) >> shift


class SubsampleConfig(StageConfig):
    shift: int = Field(
        1,
        ge=0,
        le=8,
        description="Right-shift of x and y: each output pixel covers 2^shift x 2^shift inputs.",
        json_schema_extra={"unit": "bits"},
    )


class BitShiftSubsample(FilterStage):
    """Coarser addresses: ``x >> shift``, ``y >> shift`` (seed 004 §15.4.2).

    Every event is kept; the sensor becomes ``ceil(w / 2^shift)`` × ``ceil(h / 2^shift)``,
    so stages after this one see the smaller size in the packets' events.
    """

    name = "subsample"
    summary = "Bit-shift subsampling: x >> shift, y >> shift; the sensor shrinks to ceil(size / 2^shift)."
    Config = SubsampleConfig

    def output_size(self, width: int, height: int) -> tuple[int, int]:
        """The sensor size this stage hands on for an input of ``width`` × ``height``."""
        return subsampled_size(width, height, self.config.shift)

    def process(self, packet: Packet) -> Packet:
        ev = packet.events
        s = self.config.shift
        w, h = self.output_size(ev.width, ev.height)
        if s == 0:
            return packet
        out = Events(ev.t, np.right_shift(ev.x, s), np.right_shift(ev.y, s), ev.p, w, h)
        return packet.with_events(out)
