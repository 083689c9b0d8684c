"""Hot-pixel masks and the stage that drops hot pixels' events.

A mask is a small JSON file::

    {"width": 346, "height": 260,
     "pixels": [[x, y], ...],
     "rates_hz": [r, ...],            # optional, one per pixel: the learned rate
     "camera_serial": "DAVIS346_00000002",   # optional
     "created": "2026-12-13T16:40:00Z",       # optional, ISO 8601
     "method": "rate >= 100 Hz over [0, 5] s"}  # optional, how it was made

:class:`HotPixelMask` loads, saves, merges (union), edits it and turns it into a
boolean image; :mod:`evsort.plugins.filters.calibration` learns one from a recording.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
from pathlib import Path

import numpy as np

from evsort.inspection.errors import ConfigError, FormatError
from evsort.inspection.packets import Packet
from evsort.inspection.stages import Field, FilterStage, StageConfig, StreamContext

from ._compact import OutputColumns, filter_by_pixel

__all__ = ["HotPixelMask", "HotPixelFilter"]


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat().replace("+00:00", "Z")


class HotPixelMask:
    """A set of hot pixels of one sensor, with optional learned rates and provenance.

    Parameters
    ----------
    width, height : int
        Sensor size the mask belongs to.
    pixels : array-like of shape (n, 2), optional
        ``[x, y]`` pairs; duplicates are merged.
    rates_hz : array-like of n floats, optional
        The rate each pixel was found with (kept through edits; NaN when unknown).
    camera_serial, created, method : str, optional
        Provenance written into the file.
    """

    def __init__(self, width: int, height: int, pixels=None, *, rates_hz=None, camera_serial: str | None = None,
                 created: str | None = None, method: str | None = None):
        if int(width) <= 0 or int(height) <= 0:
            raise ConfigError(f"hot-pixel mask: sensor size must be positive, got {width}x{height}")
        self.width = int(width)
        self.height = int(height)
        self.camera_serial = camera_serial
        self.created = created or _now()
        self.method = method
        xy = np.asarray(pixels if pixels is not None else np.empty((0, 2)), dtype=np.int64).reshape(-1, 2)
        rates = np.full(len(xy), np.nan) if rates_hz is None else np.asarray(rates_hz, dtype=np.float64).reshape(-1)
        if rates.shape[0] != xy.shape[0]:
            raise ConfigError(f"hot-pixel mask: {xy.shape[0]} pixels but {rates.shape[0]} rates")
        self._check_inside(xy)
        self._set(xy, rates)

    # internal representation: sorted unique flat indices y*W + x, with rates ---------------
    def _check_inside(self, xy: np.ndarray, where: str = "hot-pixel mask") -> None:
        bad = (xy[:, 0] < 0) | (xy[:, 0] >= self.width) | (xy[:, 1] < 0) | (xy[:, 1] >= self.height)
        if bad.any():
            x, y = xy[np.argmax(bad)]
            raise ConfigError(f"{where}: pixel [{x}, {y}] is outside the {self.width}x{self.height} sensor")

    def _set(self, xy: np.ndarray, rates: np.ndarray) -> None:
        flat = xy[:, 1] * self.width + xy[:, 0]
        # on duplicates keep the highest known rate
        order = np.lexsort((-np.nan_to_num(rates, nan=-np.inf), flat))
        flat, rates = flat[order], rates[order]
        first = np.ones(len(flat), bool)
        first[1:] = flat[1:] != flat[:-1]
        self._flat = flat[first]
        self._rates = rates[first]

    # views ----------------------------------------------------------------------------
    @property
    def pixels(self) -> np.ndarray:
        """``(n, 2)`` int array of ``[x, y]``, in row-major order."""
        return np.stack([self._flat % self.width, self._flat // self.width], axis=1)

    @property
    def rates_hz(self) -> np.ndarray:
        return self._rates.copy()

    @property
    def flat_indices(self) -> np.ndarray:
        """Sorted ``y * width + x`` of the hot pixels."""
        return self._flat.copy()

    def __len__(self) -> int:
        return int(self._flat.shape[0])

    def __contains__(self, xy) -> bool:
        x, y = xy
        if not (0 <= x < self.width and 0 <= y < self.height):
            return False
        f = int(y) * self.width + int(x)
        i = int(np.searchsorted(self._flat, f))
        return i < len(self._flat) and self._flat[i] == f

    def __eq__(self, other) -> bool:
        if not isinstance(other, HotPixelMask):
            return NotImplemented
        return (self.width, self.height) == (other.width, other.height) and np.array_equal(self._flat, other._flat)

    __hash__ = None

    def __repr__(self) -> str:
        return f"HotPixelMask({len(self)} pixels, sensor {self.width}x{self.height})"

    def as_image(self) -> np.ndarray:
        """Boolean image of shape ``(height, width)``, True at hot pixels."""
        img = np.zeros(self.width * self.height, bool)
        img[self._flat] = True
        return img.reshape(self.height, self.width)

    @classmethod
    def from_image(cls, image, **kw) -> "HotPixelMask":
        """The mask of an image's non-zero pixels (shape ``(height, width)``)."""
        img = np.asarray(image)
        if img.ndim != 2:
            raise ConfigError(f"hot-pixel mask image must be 2-D (height, width), got shape {img.shape}")
        ys, xs = np.nonzero(img)
        return cls(img.shape[1], img.shape[0], np.stack([xs, ys], axis=1), **kw)

    # editing ------------------------------------------------------------------------------
    def check_sensor(self, width: int, height: int, where: str = "hot-pixel mask") -> None:
        """Raise :class:`ConfigError` unless the mask was made for a ``width`` × ``height`` sensor."""
        if (int(width), int(height)) != (self.width, self.height):
            raise ConfigError(f"{where} is for a {self.width}x{self.height} sensor, the stream is {width}x{height}")

    def add(self, pixels, rates_hz=None) -> "HotPixelMask":
        """Add ``[x, y]`` pairs (in place); returns self."""
        xy = np.asarray(pixels, dtype=np.int64).reshape(-1, 2)
        self._check_inside(xy, "hot-pixel mask add")
        rates = np.full(len(xy), np.nan) if rates_hz is None else np.asarray(rates_hz, dtype=np.float64).reshape(-1)
        self._set(np.concatenate([self.pixels, xy]), np.concatenate([self._rates, rates]))
        return self

    def remove(self, pixels) -> "HotPixelMask":
        """Remove ``[x, y]`` pairs (in place; pairs not in the mask are ignored); returns self."""
        xy = np.asarray(pixels, dtype=np.int64).reshape(-1, 2)
        drop = xy[:, 1] * self.width + xy[:, 0]
        keep = ~np.isin(self._flat, drop)
        self._flat, self._rates = self._flat[keep], self._rates[keep]
        return self

    def merge(self, *others: "HotPixelMask") -> "HotPixelMask":
        """A new mask holding the union of this and ``others`` (same sensor size required)."""
        xy, rates, methods = [self.pixels], [self._rates], [self.method or "?"]
        serial = self.camera_serial
        for o in others:
            if (o.width, o.height) != (self.width, self.height):
                raise ConfigError(
                    f"cannot merge a {o.width}x{o.height} hot-pixel mask into a {self.width}x{self.height} one"
                )
            if serial and o.camera_serial and o.camera_serial != serial:
                raise ConfigError(f"cannot merge hot-pixel masks of cameras {serial!r} and {o.camera_serial!r}")
            serial = serial or o.camera_serial
            xy.append(o.pixels)
            rates.append(o._rates)
            methods.append(o.method or "?")
        return HotPixelMask(self.width, self.height, np.concatenate(xy), rates_hz=np.concatenate(rates),
                            camera_serial=serial, method="union of: " + "; ".join(methods))

    # files ----------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        d = {"width": self.width, "height": self.height, "pixels": self.pixels.tolist()}
        if not np.all(np.isnan(self._rates)):
            d["rates_hz"] = [None if math.isnan(r) else round(float(r), 4) for r in self._rates]
        d["camera_serial"] = self.camera_serial
        d["created"] = self.created
        d["method"] = self.method
        return d

    def save(self, path) -> Path:
        path = Path(path)
        path.write_text(json.dumps(self.to_dict(), indent=1) + "\n")
        return path

    @classmethod
    def load(cls, path) -> "HotPixelMask":
        """Read a mask file; a malformed one raises :class:`FormatError` naming the file (and line)."""
        path = Path(path)
        try:
            text = path.read_text()
        except FileNotFoundError:
            raise ConfigError(f"hot-pixel mask file not found: {path}") from None
        except (OSError, UnicodeDecodeError) as e:
            raise FormatError(path, f"cannot read hot-pixel mask: {e}") from None
        try:
            d = json.loads(text)
        except json.JSONDecodeError as e:
            raise FormatError(path, f"not valid JSON: {e.msg}", line=e.lineno) from None
        if not isinstance(d, dict):
            raise FormatError(path, "a hot-pixel mask is a JSON object with width, height and pixels")
        missing = [k for k in ("width", "height", "pixels") if k not in d]
        if missing:
            raise FormatError(path, f"hot-pixel mask lacks {', '.join(missing)}")
        try:
            w, h = int(d["width"]), int(d["height"])
            pixels = np.asarray(d["pixels"], dtype=np.int64).reshape(-1, 2)
            if len(d["pixels"]) and pixels.shape[0] != len(d["pixels"]):
                raise ValueError("each pixel must be [x, y]")
            rates = d.get("rates_hz")
            if rates is not None:
                rates = np.array([np.nan if r is None else float(r) for r in rates], dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise FormatError(path, f"bad hot-pixel mask field: {e}") from None
        try:
            return cls(w, h, pixels, rates_hz=rates, camera_serial=d.get("camera_serial"),
                       created=d.get("created"), method=d.get("method"))
        except ConfigError as e:
            raise FormatError(path, str(e)) from None


def _load_mask(path: str, width: int, height: int, stage: str) -> HotPixelMask:
    mask = HotPixelMask.load(path)
    mask.check_sensor(width, height, where=f"{stage}: mask {path}")
    return mask


# --- the stage ---------------------------------------------------------------------------


class HotPixelConfig(StageConfig):
    mask: str | None = Field(None, description="Hot-pixel mask JSON file (from `evsort calibrate hot-pixels`).",
                             json_schema_extra={"path": True})
    pixels: list[tuple[int, int]] = Field(
        default_factory=list, description="Extra hot pixels as [x, y] pairs, added to the file's."
    )


class HotPixelFilter(FilterStage):
    """Drops every event of the pixels in a hot-pixel mask.

    The mask comes from the ``mask`` file and/or the ``pixels`` list, or is handed
    over directly with :meth:`set_mask` (the GUI does that after learning or editing).
    A mask made for another sensor size raises :class:`ConfigError`.
    """

    name = "hot_pixels"
    summary = "Drop events of known hot pixels (mask JSON from `evsort calibrate hot-pixels`)."
    Config = HotPixelConfig

    def __init__(self, config=None, **overrides):
        super().__init__(config, **overrides)
        self._mask: HotPixelMask | None = None
        self._given: HotPixelMask | None = None
        self._image: np.ndarray | None = None
        self._out = OutputColumns()

    def set_mask(self, mask: HotPixelMask | None) -> None:
        """Use ``mask`` (in addition to the configured file and pixels); None forgets it."""
        self._given = mask
        self._mask = self._image = None

    @property
    def mask(self) -> HotPixelMask | None:
        """The mask in use (after :meth:`setup` or the first packet)."""
        return self._mask

    def on_config_changed(self) -> None:
        self._mask = self._image = None

    def _build(self, width: int, height: int) -> None:
        parts = []
        if self.config.mask:
            parts.append(_load_mask(self.config.mask, width, height, self.name))
        if self.config.pixels:
            extra = HotPixelMask(width, height, method="pixels listed in the pipeline")
            try:
                extra.add(self.config.pixels)
            except ConfigError as e:
                raise ConfigError(f"{self.name}.pixels: {e}") from None
            parts.append(extra)
        if self._given is not None:
            self._given.check_sensor(width, height, where=f"{self.name}: the given mask")
            parts.append(self._given)
        mask = parts[0].merge(*parts[1:]) if len(parts) > 1 else (parts[0] if parts else HotPixelMask(width, height))
        self._mask = mask
        self._image = np.ascontiguousarray(mask.as_image().reshape(-1).view(np.uint8))

    def setup(self, context: StreamContext) -> None:
        super().setup(context)
        self._build(context.width, context.height)

    def mask_for(self, width: int, height: int) -> HotPixelMask:
        """The mask in use for a ``width`` x ``height`` sensor (built when the config or the size changed).

        A :class:`~evsort.plugins.filters.noise.SpatioTemporalFilter` right behind this
        stage reads it to drop these pixels in its own pass (see ``Runner``'s fusion).
        """
        if self._mask is None or (self._mask.width, self._mask.height) != (width, height):
            self._build(width, height)
        return self._mask

    def process(self, packet: Packet) -> Packet:
        ev = packet.events
        if self._mask is None or (self._mask.width, self._mask.height) != ev.sensor_size:
            self._build(ev.width, ev.height)
        if len(self._mask) == 0 or len(ev) == 0:
            return packet
        out = self._out
        at = out.reserve(len(ev))
        m = filter_by_pixel(ev.t, ev.x, ev.y, ev.p, self._image, ev.width, False, out.buf, at)
        return packet.with_events(out.events(at, m, ev.width, ev.height))
