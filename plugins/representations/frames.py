"""Frame-like representations: event histogram, time surface, recency image, voxel grid, spike tensor.

Every function takes :class:`~evsort.inspection.events.Events` in ROI coordinates
(the image is ``events.height x events.width``) or an
:class:`~evsort.inspection.objects.ObjectSample` (then its windowed events, and its
window as the default time span / read-out time). Polarity channels are ordered
0 = OFF (p = -1), 1 = ON (p = +1), as in tonic.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from evsort.inspection.errors import ConfigError

from ._common import as_events, positive, reference_time, span
from ._kernels import (
    NEVER,
    exp_decay_kernel,
    histogram_kernel,
    last_times_kernel,
    lut_kernel,
    spikes_kernel,
    voxel_grid_kernel,
)

__all__ = ["histogram", "recency", "recency_lut", "spikes", "time_surface", "voxel_grid"]


def histogram(events) -> np.ndarray:
    """Two-channel event counts.

    Returns
    -------
    ndarray, float32, shape (2, H, W)
        ``[0]`` OFF counts, ``[1]`` ON counts per pixel.
    """
    ev, _ = as_events(events, "histogram")
    out = np.zeros((2, ev.height, ev.width), np.float32)
    histogram_kernel(ev.x, ev.y, ev.p, out)
    return out


def time_surface(events, *, tau_us: float = 1000.0, t_ref: int | None = None) -> np.ndarray:
    """Per-polarity exponential time surface ``exp(-(t_ref - t_last) / tau)`` (0 where a pixel never fired).

    Parameters
    ----------
    tau_us : float
        Decay time constant.
    t_ref : int, optional
        Read-out time; default the sample's window end, else the last event's time.

    Returns
    -------
    ndarray, float32, shape (2, H, W)
        ``[0]`` OFF, ``[1]`` ON.
    """
    ev, win = as_events(events, "time_surface")
    positive("time_surface", tau_us=tau_us)
    tr = reference_time(ev, win, t_ref, "time_surface")
    last = np.full((2, ev.height, ev.width), NEVER, np.int64)
    last_times_kernel(ev.t, ev.x, ev.y, ev.p, last, True)
    out = np.empty((2, ev.height, ev.width), np.float32)
    exp_decay_kernel(last.reshape(-1), tr, float(tau_us), out.reshape(-1))
    return out


@lru_cache(maxsize=16)
def recency_lut(ts_us: float, i_max: int) -> np.ndarray:
    """The recency lookup table over whole µs: ``round(i_max * exp(-dt / ts))`` as uint8, up to where it reaches 0."""
    # exp(-dt/ts) * i_max < 0.5 from dt = ts * ln(2 i_max) on: the table ends there
    n = int(math.ceil(ts_us * math.log(2.0 * max(i_max, 1)))) + 1
    lut = np.rint(i_max * np.exp(-np.arange(n, dtype=np.float64) / ts_us))
    return lut.astype(np.uint8)


def recency(events, *, ts_us: float = 20_000.0, i_max: int = 255, t_ref: int | None = None) -> np.ndarray:
    """Seed 000's polarity-agnostic recency image ``I = i_max * exp(-dt / Ts)``, dt since the pixel's last event.

    Read through a lookup table over whole µs (:func:`recency_lut`), as the paper
    suggests for low-end processors.

    Parameters
    ----------
    ts_us : float
        Ts: 20 ms for fast near-field motion, 100 ms for slow motion (seed 000).
    i_max : int
        Imax, at most 255.
    t_ref : int, optional
        Read-out time; default the sample's window end, else the last event's time.

    Returns
    -------
    ndarray, uint8, shape (H, W)
        0 where the pixel never fired.
    """
    ev, win = as_events(events, "recency")
    positive("recency", ts_us=ts_us)
    if not 0 < int(i_max) <= 255:
        raise ConfigError(f"recency: i_max must be in 1..255, got {i_max}")
    tr = reference_time(ev, win, t_ref, "recency")
    last = np.full((1, ev.height, ev.width), NEVER, np.int64)
    last_times_kernel(ev.t, ev.x, ev.y, ev.p, last, False)
    out = np.empty((ev.height, ev.width), np.uint8)
    lut_kernel(last.reshape(-1), tr, recency_lut(float(ts_us), int(i_max)), out.reshape(-1))
    return out


def voxel_grid(events, *, n_bins: int = 5, t_start: int | None = None, t_end: int | None = None,
               convention: str = "e2vid") -> np.ndarray:
    """Voxel grid (Zhu et al. 2019; seed 003): signed polarity split bilinearly over ``n_bins`` time bins.

    Parameters
    ----------
    n_bins : int
        Time bins C.
    t_start, t_end : int, optional
        Time span mapped onto the bins; default the sample's window, else the
        first and last event.
    convention : {"e2vid", "tonic"}
        ``"e2vid"``: ``tau = (C - 1) (t - t_start) / (t_end - t_start)``, so the first
        event falls on bin 0 and the last on bin C-1 (rpg_e2vid). ``"tonic"``:
        tonic's ``ToVoxelGrid`` scaling by C; an event at ``t_end`` then falls
        beyond the last bin and is dropped, as in tonic. When ``t_end == t_start``
        every event lands in bin 0.

    Returns
    -------
    ndarray, float32, shape (n_bins, H, W)
    """
    ev, win = as_events(events, "voxel_grid")
    if int(n_bins) < 1:
        raise ConfigError(f"voxel_grid: n_bins must be at least 1, got {n_bins}")
    if convention not in ("e2vid", "tonic"):
        raise ConfigError(f"voxel_grid: unknown convention {convention!r}; choose 'e2vid' or 'tonic'")
    t0, t1 = span(ev, win, t_start, t_end, "voxel_grid")
    n_bins = int(n_bins)
    steps = (n_bins - 1) if convention == "e2vid" else n_bins
    scale = steps / (t1 - t0) if t1 > t0 else 0.0
    out = np.zeros((n_bins, ev.height, ev.width), np.float32)
    voxel_grid_kernel(ev.t, ev.x, ev.y, ev.p, t0, scale, n_bins, out)
    return out


def spikes(events, *, n_bins: int = 25, t_start: int | None = None, t_end: int | None = None,
           count: bool = False) -> np.ndarray:
    """Spike tensor for spiking networks: which pixel fired with which polarity in which time bin.

    ``[t_start, t_end)`` is cut into ``n_bins`` equal bins (default the sample's
    window, else first event to last event + 1); events outside go to the first
    or last bin.

    Parameters
    ----------
    n_bins : int
        Time bins (25 bins of 100 µs over the paper's 2.5 ms ball window).
    count : bool
        False: 1 where a pixel spiked in a bin; True: the number of events.

    Returns
    -------
    ndarray, uint8 (``count=False``) or uint16, shape (n_bins, 2, H, W)
        Channel 0 OFF, 1 ON.
    """
    ev, win = as_events(events, "spikes")
    if int(n_bins) < 1:
        raise ConfigError(f"spikes: n_bins must be at least 1, got {n_bins}")
    t_end_default = t_end
    if t_end is None and win is None and len(ev):
        t_end_default = int(ev.t[-1]) + 1
    t0, t1 = span(ev, win, t_start, t_end_default, "spikes")
    length = max(t1 - t0, 1)
    out = np.zeros((int(n_bins), 2, ev.height, ev.width), np.uint16 if count else np.uint8)
    # bin width length / n_bins as the exact fraction (num, den): bin = (t - t0) * n_bins // length
    spikes_kernel(ev.t, ev.x, ev.y, ev.p, t0, np.int64(length), np.int64(n_bins), int(n_bins), out, bool(count))
    return out
