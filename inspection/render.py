"""Images of an event stream for viewers: event frame, time surface, recency image, event-rate timeline.

:class:`FrameAccumulator` keeps, per pixel, the time and polarity of the last
event and the events of the last ``accumulation_us`` (a window of packets). From
that it renders

* the **event frame** — events of the window in polarity colours (ON, OFF; a
  pixel with both shows the majority, brighter with more events);
* the **time surface** — ``exp(−Δt / tau)`` of each pixel's last event, signed by
  its polarity (ON towards the ON colour, OFF towards the OFF colour);
* the **recency image** — ``I = 255 · exp(−Δt / tau)`` grey, polarity ignored;

where ``Δt`` is the render time minus the pixel's last event time. All per-event
and per-pixel loops are numba kernels; Python only manages the packet window.
Nothing here imports Qt: the GUI and the rerun logger share it.
"""

from __future__ import annotations

from collections import deque

import numba
import numpy as np

from .events import Events

__all__ = [
    "ON_COLOUR",
    "OFF_COLOUR",
    "VIEW_MODES",
    "FrameAccumulator",
    "event_frame_rgb",
    "recency_image",
    "time_surface_rgb",
    "rate_histogram",
    "count_polarities",
    "update_last_times",
]

#: Colours of ON and OFF events on a dark background (RGB).
ON_COLOUR = (255, 200, 40)
OFF_COLOUR = (60, 140, 255)
BACKGROUND = (12, 12, 16)
#: Views :meth:`FrameAccumulator.render` knows.
VIEW_MODES = ("events", "time_surface", "recency", "frame")

_NEVER = np.iinfo(np.int64).min // 2


@numba.njit(cache=True, nogil=True)
def count_polarities(x, y, p, width, on, off):
    """Add each event to ``on`` or ``off`` (flat ``y * width + x`` int32 counters)."""
    for i in range(x.shape[0]):
        k = np.int64(y[i]) * width + np.int64(x[i])
        if p[i] > 0:
            on[k] += 1
        else:
            off[k] += 1


@numba.njit(cache=True, nogil=True)
def update_last_times(t, x, y, p, width, last_t, last_p):
    """Remember each pixel's latest event (events in time order: the last one wins)."""
    for i in range(t.shape[0]):
        k = np.int64(y[i]) * width + np.int64(x[i])
        last_t[k] = t[i]
        last_p[k] = p[i]


@numba.njit(cache=True, nogil=True)
def _event_frame_rgb(on, off, saturation, on_c, off_c, bg, out):
    n = on.shape[0]
    for k in range(n):
        a = on[k]
        b = off[k]
        if a == 0 and b == 0:
            out[k, 0] = bg[0]
            out[k, 1] = bg[1]
            out[k, 2] = bg[2]
            continue
        c = on_c if a >= b else off_c
        m = a if a >= b else b
        # 1 event already well visible, `saturation` events full colour
        g = 0.45 + 0.55 * min(1.0, (m - 1) / max(1.0, saturation - 1.0))
        for j in range(3):
            out[k, j] = np.uint8(bg[j] + (c[j] - bg[j]) * g)


@numba.njit(cache=True, nogil=True)
def _recency(last_t, t_now, tau_us, out):
    inv = 1.0 / tau_us
    for k in range(last_t.shape[0]):
        dt = t_now - last_t[k]
        if dt < 0:
            dt = 0
        v = 255.0 * np.exp(-dt * inv)
        out[k] = np.uint8(v) if v >= 1.0 else np.uint8(0)


@numba.njit(cache=True, nogil=True)
def _time_surface_rgb(last_t, last_p, t_now, tau_us, on_c, off_c, bg, out):
    inv = 1.0 / tau_us
    for k in range(last_t.shape[0]):
        dt = t_now - last_t[k]
        if dt < 0:
            dt = 0
        g = np.exp(-dt * inv)
        c = on_c if last_p[k] > 0 else off_c
        for j in range(3):
            out[k, j] = np.uint8(bg[j] + (c[j] - bg[j]) * g)


@numba.njit(cache=True, nogil=True)
def _histogram(t, t0, bin_us, out):
    n = out.shape[0]
    for i in range(t.shape[0]):
        b = (t[i] - t0) // bin_us
        if 0 <= b < n:
            out[b] += 1


def _rgb(c) -> np.ndarray:
    return np.asarray(c, dtype=np.float64)


def event_frame_rgb(on: np.ndarray, off: np.ndarray, width: int, height: int, *, saturation: float = 4.0) -> np.ndarray:
    """``(height, width, 3)`` uint8 image of ON/OFF counts in polarity colours."""
    out = np.empty((width * height, 3), np.uint8)
    _event_frame_rgb(on, off, float(saturation), _rgb(ON_COLOUR), _rgb(OFF_COLOUR), _rgb(BACKGROUND), out)
    return out.reshape(height, width, 3)


def recency_image(last_t: np.ndarray, t_now: int, tau_us: float, width: int, height: int) -> np.ndarray:
    """``(height, width)`` uint8 ``255 · exp(−(t_now − last_t) / tau)``; 0 where no event came."""
    out = np.empty(width * height, np.uint8)
    _recency(last_t, np.int64(t_now), float(tau_us), out)
    return out.reshape(height, width)


def time_surface_rgb(
    last_t: np.ndarray, last_p: np.ndarray, t_now: int, tau_us: float, width: int, height: int
) -> np.ndarray:
    """``(height, width, 3)`` uint8 time surface, decaying from the polarity colour to the background."""
    out = np.empty((width * height, 3), np.uint8)
    _time_surface_rgb(
        last_t, last_p, np.int64(t_now), float(tau_us), _rgb(ON_COLOUR), _rgb(OFF_COLOUR), _rgb(BACKGROUND), out
    )
    return out.reshape(height, width, 3)


def rate_histogram(t: np.ndarray, t0: int, bin_us: int, n_bins: int, out: np.ndarray | None = None) -> np.ndarray:
    """Add the events of ``t`` to ``n_bins`` bins of ``bin_us`` from ``t0`` (int64 counts; events outside are
    ignored)."""
    if out is None:
        out = np.zeros(int(n_bins), np.int64)
    _histogram(np.ascontiguousarray(t, np.int64), np.int64(t0), np.int64(bin_us), out)
    return out


class FrameAccumulator:
    """What a viewer needs to draw an event stream at a given time.

    Parameters
    ----------
    width, height : int
        Sensor size.
    accumulation_us : int
        Span of the event frame: events in ``(t − accumulation_us, t]``.
    tau_us : float, optional
        Decay constant of the time surface and recency image (default: the accumulation time).
    """

    def __init__(self, width: int, height: int, accumulation_us: int = 10_000, tau_us: float | None = None):
        self.width = int(width)
        self.height = int(height)
        self.accumulation_us = max(1, int(accumulation_us))
        self.tau_us = float(tau_us) if tau_us else float(self.accumulation_us)
        self.clear()

    def clear(self) -> None:
        """Forget every event (on seek)."""
        n = self.width * self.height
        self.last_t = np.full(n, _NEVER, np.int64)
        self.last_p = np.zeros(n, np.int8)
        self._window: deque[Events] = deque()
        self._window_events = 0
        self.t_now: int | None = None
        self.frame: np.ndarray | None = None
        self.frame_t: int | None = None

    def set_accumulation(self, accumulation_us: int, tau_us: float | None = None) -> None:
        self.accumulation_us = max(1, int(accumulation_us))
        self.tau_us = float(tau_us) if tau_us else float(self.accumulation_us)

    def add(self, events: Events, t_now: int | None = None) -> None:
        """Take in events (in time order); ``t_now`` is the time reached (default: the last event's)."""
        if len(events):
            update_last_times(events.t, events.x, events.y, events.p, self.width, self.last_t, self.last_p)
            self._window.append(events)
            self._window_events += len(events)
            t_last = int(events.t[-1])
            t_now = t_last if t_now is None else max(int(t_now), t_last)
        if t_now is not None:
            self.t_now = t_now if self.t_now is None else max(self.t_now, int(t_now))
        self._trim()

    def set_time(self, t_now: int | None) -> None:
        """Move the render time forward without new events (time passes, the window slides)."""
        if t_now is not None:
            self.t_now = int(t_now) if self.t_now is None else max(self.t_now, int(t_now))
            self._trim()

    def add_frame(self, image: np.ndarray, t: int) -> None:
        """The latest intensity frame (DAVIS APS), shown by the ``frame`` view."""
        self.frame = image
        self.frame_t = int(t)

    def _trim(self) -> None:
        if self.t_now is None:
            return
        t_min = self.t_now - self.accumulation_us
        while self._window and int(self._window[0].t[-1]) <= t_min:
            self._window_events -= len(self._window.popleft())

    def window_events(self) -> Events:
        """The events of ``(t_now − accumulation_us, t_now]``."""
        if self.t_now is None or not self._window:
            return Events.empty(self.width, self.height)
        ev = Events.concatenate(list(self._window), self.width, self.height)
        return ev.time_slice(self.t_now - self.accumulation_us + 1, None)

    def window_count(self) -> int:
        """Number of events in ``(t_now − accumulation_us, t_now]``."""
        if self.t_now is None:
            return 0
        t_min = self.t_now - self.accumulation_us + 1
        n = 0
        for ev in self._window:
            n += len(ev) - int(np.searchsorted(ev.t, t_min, "left")) if int(ev.t[0]) < t_min else len(ev)
        return n

    def counts(self) -> tuple[np.ndarray, np.ndarray]:
        """Flat ON and OFF event counts of the window."""
        n = self.width * self.height
        on = np.zeros(n, np.int32)
        off = np.zeros(n, np.int32)
        if self.t_now is not None:
            t_min = self.t_now - self.accumulation_us + 1
            for ev in self._window:
                if int(ev.t[0]) < t_min:
                    ev = ev.time_slice(t_min, None)
                count_polarities(ev.x, ev.y, ev.p, self.width, on, off)
        return on, off

    def render(self, mode: str = "events") -> np.ndarray:
        """The image of ``mode`` (one of :data:`VIEW_MODES`) at :attr:`t_now`.

        ``events`` and ``time_surface`` give ``(h, w, 3)`` uint8 RGB, ``recency``
        ``(h, w)`` uint8 and ``frame`` the latest frame as read (a black image
        before the first one).
        """
        t = self.t_now if self.t_now is not None else 0
        if mode == "events":
            on, off = self.counts()
            return event_frame_rgb(on, off, self.width, self.height)
        if mode == "time_surface":
            return time_surface_rgb(self.last_t, self.last_p, t, self.tau_us, self.width, self.height)
        if mode == "recency":
            return recency_image(self.last_t, t, self.tau_us, self.width, self.height)
        if mode == "frame":
            if self.frame is None:
                return np.zeros((self.height, self.width), np.uint8)
            return self.frame
        raise ValueError(f"unknown view {mode!r} (known: {', '.join(VIEW_MODES)})")


def object_image_rgb(sample, *, saturation: float = 8.0) -> np.ndarray:
    """``(roi, roi, 3)`` uint8: an object sample's ROI events over its whole life, in polarity colours."""
    n = sample.roi_size
    on = np.zeros(n * n, np.int32)
    off = np.zeros(n * n, np.int32)
    ev = sample.events
    if len(ev):
        keep = (ev.x < n) & (ev.y < n)
        count_polarities(ev.x[keep], ev.y[keep], ev.p[keep], n, on, off)
    return event_frame_rgb(on, off, n, n, saturation=saturation)
