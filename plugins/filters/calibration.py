"""Hot-pixel learning: count events per pixel over a (static) span, flag the outliers.

Hot pixels fire at a constantly high rate. Over a stretch where the camera sees a
rigid scene, :func:`learn_hot_pixels` counts each pixel's events and marks a pixel
hot when it passes *every* enabled test:

* **min-count guard** — at least ``min_count`` events (so a few stray events in a
  short span never make a pixel hot);
* **absolute rate** — ``count / span >= rate_hz`` (when ``rate_hz`` is given);
* **robust outlier rule** — ``count > median + sigma · scale`` (when ``sigma`` is
  given), where median and scale are taken over the *active* pixels (count > 0)
  and ``scale = max(1.4826 · MAD, sqrt(median), 1)``. 1.4826·MAD estimates the
  standard deviation of normal data; the ``sqrt(median)`` floor is the Poisson
  spread of a pixel firing at the median rate, which keeps the rule sane when
  most active pixels have the same tiny count (MAD = 0).

The functions take a :class:`~evsort.inspection.io.base.Reader`, a path, an
:class:`~evsort.inspection.events.Events` or any iterable of chunks, so the GUI
and the CLI (``evsort calibrate hot-pixels``) share them.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Iterable, Iterator

import numba
import numpy as np

from evsort.inspection.errors import ConfigError
from evsort.inspection.events import Events, RecordingChunk

__all__ = ["PixelCounts", "HotPixelReport", "count_events", "learn_hot_pixels", "hot_pixel_rule"]

_SERIAL_KEYS = ("camera_serial", "serial", "camera_id", "camera")


@numba.njit(cache=True, nogil=True)
def _accumulate(x, y, width, counts):
    for i in range(x.shape[0]):
        counts[np.int64(y[i]) * width + np.int64(x[i])] += 1


@dataclass
class PixelCounts:
    """Events per pixel over ``[t_from, t_to)`` µs (absolute stream times)."""

    counts: np.ndarray  # (height, width) int64
    t_from: int
    t_to: int
    events: int
    camera_serial: str | None = None

    @property
    def width(self) -> int:
        return int(self.counts.shape[1])

    @property
    def height(self) -> int:
        return int(self.counts.shape[0])

    @property
    def duration_s(self) -> float:
        return max(self.t_to - self.t_from, 0) / 1e6

    def rates_hz(self) -> np.ndarray:
        """Events per second per pixel, ``(height, width)``."""
        d = self.duration_s
        return self.counts / d if d > 0 else np.zeros(self.counts.shape)


def _chunks_of(source) -> tuple[Iterator[RecordingChunk], int | None, int | None, str | None, object]:
    """(chunks, width, height, serial, reader-to-close) for any supported source."""
    if isinstance(source, (str, os.PathLike)):
        from evsort.inspection.io import open_recording

        reader = open_recording(source)
        return reader.chunks(), reader.width, reader.height, _serial(reader.info.metadata), reader
    if isinstance(source, Events):
        return iter([RecordingChunk(source)]), source.width, source.height, None, None
    if isinstance(source, RecordingChunk):
        return iter([source]), source.events.width, source.events.height, None, None
    info = getattr(source, "info", None)
    if info is not None and hasattr(source, "chunks"):
        return source.chunks(), int(info.width), int(info.height), _serial(info.metadata), None
    if isinstance(source, Iterable):
        return iter(source), None, None, None, None
    raise TypeError(f"cannot count events of {type(source).__name__}")


def _serial(meta: dict | None) -> str | None:
    for k in _SERIAL_KEYS:
        v = (meta or {}).get(k)
        if v:
            return str(v)
    return None


def count_events(source, from_s: float | None = None, to_s: float | None = None) -> PixelCounts:
    """Count events per pixel between ``from_s`` and ``to_s`` seconds after the first event.

    Streams the source chunk by chunk and stops reading once past ``to_s``.

    Parameters
    ----------
    source : Reader, path, Events or iterable of RecordingChunk/Events
        The recording.
    from_s, to_s : float, optional
        The span, in seconds relative to the first event; default all of it.
    """
    if from_s is not None and from_s < 0:
        raise ConfigError(f"--from-s must be >= 0, got {from_s}")
    if from_s is not None and to_s is not None and to_s <= from_s:
        raise ConfigError(f"empty span: --to-s {to_s} is not after --from-s {from_s}")
    chunks, width, height, serial, reader = _chunks_of(source)
    counts = None
    t_first = t_lo = t_hi = None
    t_last = None
    covered = False  # the recording reaches past the span's end
    n = 0
    try:
        for chunk in chunks:
            ev = chunk.events if isinstance(chunk, RecordingChunk) else chunk
            if counts is None:
                width, height = ev.width, ev.height
                counts = np.zeros(width * height, np.int64)
            if len(ev) == 0:
                continue
            if t_first is None:
                t_first = int(ev.t[0])
                t_lo = t_first + (0 if from_s is None else int(round(from_s * 1e6)))
                t_hi = None if to_s is None else t_first + int(round(to_s * 1e6))
            if t_hi is not None and int(ev.t[-1]) >= t_hi:
                covered = True
            part = ev.time_slice(t_lo, t_hi)
            if len(part):
                _accumulate(part.x, part.y, width, counts)
                n += len(part)
                t_last = int(part.t[-1])
            if covered:
                break
    finally:
        if reader is not None:
            reader.close()
    if counts is None:
        if width is None:
            raise ConfigError("no events to learn hot pixels from")
        counts = np.zeros(width * height, np.int64)
    if n == 0:
        raise ConfigError("no events in the calibration span" + (f" [{from_s}, {to_s}] s" if from_s or to_s else ""))
    t_to = t_hi if covered else t_last + 1
    return PixelCounts(counts.reshape(height, width), t_lo, t_to, n, serial)


def hot_pixel_rule(counts: np.ndarray, duration_s: float, *, rate_hz: float | None = None, sigma: float | None = 5.0,
                   min_count: int = 5) -> tuple[np.ndarray, dict]:
    """Boolean image of hot pixels and the thresholds used (see the module doc)."""
    if rate_hz is None and not sigma:
        raise ConfigError("give a rate threshold (--rate-hz) or an outlier rule (--sigma), or both")
    if rate_hz is not None and rate_hz <= 0:
        raise ConfigError(f"--rate-hz must be > 0, got {rate_hz}")
    if sigma is not None and sigma < 0:
        raise ConfigError(f"--sigma must be >= 0, got {sigma}")
    if min_count < 1:
        raise ConfigError(f"--min-count must be >= 1, got {min_count}")
    hot = counts >= min_count
    info: dict = {"min_count": int(min_count)}
    if rate_hz is not None:
        need = rate_hz * duration_s
        hot &= counts >= need
        info["rate_hz"] = float(rate_hz)
        info["rate_count"] = float(need)
    if sigma:
        active = counts[counts > 0]
        med = float(np.median(active)) if active.size else 0.0
        mad = float(np.median(np.abs(active - med))) if active.size else 0.0
        scale = max(1.4826 * mad, math.sqrt(med), 1.0)
        limit = med + sigma * scale
        hot &= counts > limit
        info.update(sigma=float(sigma), median=med, mad=mad, scale=scale, outlier_count=limit)
    return hot, info


@dataclass
class HotPixelReport:
    """What :func:`learn_hot_pixels` found."""

    mask: "object"  # evsort.plugins.filters.hot_pixels.HotPixelMask
    counts: PixelCounts
    thresholds: dict

    def top(self, n: int = 10) -> list[tuple[int, int, int, float]]:
        """The ``n`` busiest pixels: ``(x, y, count, rate_hz)``, hot or not."""
        c = self.counts.counts.reshape(-1)
        n = min(n, int(np.count_nonzero(c)))
        idx = np.argsort(c, kind="stable")[::-1][:n]
        d = self.counts.duration_s
        w = self.counts.width
        return [(int(i % w), int(i // w), int(c[i]), float(c[i] / d) if d > 0 else 0.0) for i in idx]

    def describe(self) -> str:
        th = self.thresholds
        parts = [f"count >= {th['min_count']}"]
        if "rate_hz" in th:
            parts.append(f"rate >= {th['rate_hz']:g} Hz")
        if "sigma" in th:
            parts.append(
                f"count > median {th['median']:g} + {th['sigma']:g} x {th['scale']:.3g} (= {th['outlier_count']:.3g})"
            )
        return " and ".join(parts)


def learn_hot_pixels(source, *, from_s: float | None = None, to_s: float | None = None, rate_hz: float | None = None,
                     sigma: float | None = 5.0, min_count: int = 5, camera_serial: str | None = None) -> HotPixelReport:
    """Learn a hot-pixel mask from a span of a recording (pure function: nothing is written).

    Parameters
    ----------
    source : Reader, path, Events or iterable of chunks
        The recording; a static scene is best.
    from_s, to_s : float, optional
        Span in seconds after the first event.
    rate_hz : float, optional
        Absolute rate threshold.
    sigma : float, optional
        Robust outlier threshold in robust standard deviations; 0/None turns it off.
    min_count : int
        Minimum events of a hot pixel.
    camera_serial : str, optional
        Serial to record in the mask (default: from the file's metadata).

    Returns
    -------
    HotPixelReport
        The mask (with per-pixel rates and provenance), the counts and the thresholds.
    """
    from .hot_pixels import HotPixelMask

    pc = count_events(source, from_s, to_s)
    hot, info = hot_pixel_rule(pc.counts, pc.duration_s, rate_hz=rate_hz, sigma=sigma, min_count=min_count)
    ys, xs = np.nonzero(hot)
    rates = pc.counts[ys, xs] / pc.duration_s if pc.duration_s > 0 else np.zeros(len(xs))
    report = HotPixelReport(None, pc, info)
    start = from_s or 0.0
    span = f"[{start:g}, {start + pc.duration_s:.6g}] s"
    method = f"{report.describe()} over {span} ({pc.events} events)"
    report.mask = HotPixelMask(pc.width, pc.height, np.stack([xs, ys], axis=1), rates_hz=rates,
                               camera_serial=camera_serial or pc.camera_serial, method=method)
    return report
