"""From an object sample to what a model eats: a window of its events, then a representation.

An *input spec* (a JSON object stored in every model file) says how:

``roi_size``        the ROI the model was trained on
``window``          ``{"kind": "cbw", "length_us": 2500, ...}``, ``{"kind": "random", "length_us": 2500}`` or ``{"kind": "full"}``
``representation``  name of a representation (:data:`REPRESENTATIONS`)
``params``          that representation's parameters

The same spec is applied at training and at inference, so a model always sees
what it was trained on. The random window draws its start from the object id
and the spec's ``seed``: the same sample always gets the same window.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable, Sequence

import numba
import numpy as np
from evsort.inspection.errors import ConfigError
from evsort.inspection.events import Events
from evsort.inspection.objects import ObjectSample

__all__ = ["REPRESENTATIONS", "WINDOW_KINDS", "default_spec", "input_shape", "make_inputs", "represent", "window_events"]

WINDOW_KINDS = ("cbw", "random", "full")


# --------------------------------------------------------------------------------------------
# windows


def _random_window(sample: ObjectSample, ev: Events, length_us: int, seed: int) -> Events:
    if len(ev) == 0:
        return ev
    t0, t1 = int(ev.t[0]), int(ev.t[-1])
    span = max(0, t1 - t0 - length_us)
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, int(sample.object_id) & 0xFFFFFFFF, zlib.crc32((sample.source or "").encode())])
    start = t0 + int(rng.integers(0, span + 1))
    return ev.time_slice(start, start + length_us)


def _cbw_window(ev: Events, roi: int, window: dict) -> Events:
    from evsort.plugins.classifiers._backend import cbw_select

    start, stop = cbw_select(ev, roi, window)
    return ev.time_slice(start, stop)


def _visible_events(sample: ObjectSample) -> Events:
    if sample.fully_visible_us is None:
        return sample.events
    return sample.events.time_slice(sample.fully_visible_us[0], sample.fully_visible_us[1] + 1)


def window_events(sample: ObjectSample, window: dict) -> Events:
    """The events of ``sample`` the window spec selects (within the fully-visible span, when known)."""
    kind = window.get("kind", "full")
    if kind == "full":
        return _visible_events(sample)
    length = int(window.get("length_us", 2500))
    if kind == "random":
        return _random_window(sample, _visible_events(sample), length, int(window.get("seed", 0)))
    if kind == "cbw":
        return _cbw_window(_visible_events(sample), sample.roi_size, window)
    raise ConfigError(f"unknown window kind {kind!r}; use one of {', '.join(WINDOW_KINDS)}")


# --------------------------------------------------------------------------------------------
# representations that need nothing but the events (the others come from the representation plugins)


@numba.njit(cache=True)
def _histogram(x, y, p, roi, out):
    for i in range(x.shape[0]):
        out[1 if p[i] > 0 else 0, y[i], x[i]] += 1.0


def histogram(ev: Events, roi: int, params: dict, sample: ObjectSample) -> np.ndarray:
    """Event counts per pixel and polarity, ``(2, roi, roi)``, scaled by the largest count."""
    out = np.zeros((2, roi, roi), np.float32)
    _histogram(ev.x, ev.y, ev.p, roi, out)
    m = out.max()
    return out / m if m > 0 else out


@numba.njit(cache=True)
def _last_times(t, x, y, roi, last):
    for i in range(t.shape[0]):
        last[y[i], x[i]] = t[i]


def recency(ev: Events, roi: int, params: dict, sample: ObjectSample) -> np.ndarray:
    """Polarity-agnostic recency image (seed 000): ``exp(-(t_end - t_last) / Ts)``, ``(1, roi, roi)`` in [0, 1]."""
    ts = float(params.get("ts_us", 20_000))
    last = np.full((roi, roi), np.iinfo(np.int64).min, np.int64)
    out = np.zeros((1, roi, roi), np.float32)
    if len(ev) == 0:
        return out
    _last_times(ev.t, ev.x, ev.y, roi, last)
    seen = last > np.iinfo(np.int64).min
    out[0][seen] = np.exp(-(float(ev.t[-1]) - last[seen]) / ts)
    return out


def frames(ev: Events, roi: int, params: dict, sample: ObjectSample) -> np.ndarray:
    """The DAVIS frame crop nearest the window's middle, ``(1, roi, roi)`` in [0, 1] (zeros when the sample has none)."""
    out = np.zeros((1, roi, roi), np.float32)
    fr = sample.frames
    if fr is None or len(fr) == 0:
        return out
    mid = int(ev.t[len(ev) // 2]) if len(ev) else (sample.t_start_us + sample.t_end_us) // 2
    k = int(np.argmin(np.abs(fr.t - mid)))
    img = np.asarray(fr.images[k], np.float32)
    if img.ndim == 3:
        img = img.mean(axis=2)
    scale = 255.0 if fr.images.dtype == np.uint8 else (float(img.max()) or 1.0)
    out[0] = img[:roi, :roi] / scale
    return out


@numba.njit(cache=True)
def _spikes(t, x, y, t0, bin_us, bins, out):
    for i in range(t.shape[0]):
        b = (t[i] - t0) // bin_us
        if b >= bins:
            b = bins - 1
        out[b, y[i], x[i]] = 1.0


def spikes(ev: Events, roi: int, params: dict, sample: ObjectSample) -> np.ndarray:
    """Binary spike tensor ``(bins, roi', roi')`` (polarity-agnostic), the window cut into ``bins`` time steps.

    ``pool`` (default 1) merges ``pool x pool`` pixels into one input neuron.
    """
    bins = int(params.get("bins", 16))
    pool = int(params.get("pool", 1))
    side = -(-roi // pool)
    out = np.zeros((bins, side, side), np.float32)
    if len(ev) == 0:
        return out
    t0 = int(ev.t[0])
    length = int(params.get("length_us", 0)) or max(1, int(ev.t[-1]) - t0 + 1)
    bin_us = max(1, -(-length // bins))
    _spikes(ev.t, (ev.x // pool).astype(np.int64), (ev.y // pool).astype(np.int64), t0, bin_us, bins, out)
    return out


Representation = Callable[[Events, int, dict, ObjectSample], np.ndarray]

#: name → function(events, roi, params, sample) -> float32 array (channels, h, w).
REPRESENTATIONS: dict[str, Representation] = {
    "histogram": histogram,
    "recency": recency,
    "frames": frames,
    "spikes": spikes,
}


def _lookup(name: str) -> Representation:
    fn = REPRESENTATIONS.get(name)
    if fn is None:
        from evsort.plugins.classifiers import _backend

        fn = _backend.representation(name)
    if fn is None:
        known = sorted(set(REPRESENTATIONS) | set(_backend_names()))
        raise ConfigError(f"unknown representation {name!r}; use one of {', '.join(known)}")
    return fn


def _backend_names() -> list[str]:
    from evsort.plugins.classifiers import _backend

    return _backend.representation_names()


def represent(ev: Events, sample: ObjectSample, spec: dict) -> np.ndarray:
    """Apply the spec's representation to already-windowed events."""
    fn = _lookup(spec["representation"])
    return np.ascontiguousarray(fn(ev, int(spec["roi_size"]), dict(spec.get("params", {})), sample), dtype=np.float32)


def make_inputs(samples: Sequence[ObjectSample], spec: dict) -> np.ndarray:
    """Window + representation of every sample, stacked: ``(n, channels, h, w)`` float32."""
    arrs = [represent(window_events(s, spec["window"]), s, spec) for s in samples]
    if not arrs:
        return np.empty((0, *input_shape(spec)), np.float32)
    return np.stack(arrs)


def input_shape(spec: dict) -> tuple[int, ...]:
    """Shape of one input, found by representing an empty sample."""
    roi = int(spec["roi_size"])
    empty = ObjectSample(0, roi, Events.empty(roi, roi), 0, 0, np.empty((0, 5)))
    return tuple(represent(empty.events, empty, spec).shape)


def default_spec(roi_size: int, representation: str, window: str = "cbw", *, length_us: int | None = None, params: dict | None = None, seed: int = 0) -> dict:
    """An input spec with the paper's defaults: CBW T = 2500 µs (ROI ≤ 60, balls) or 1500 µs (beans), ρ = 1."""
    if window not in WINDOW_KINDS:
        raise ConfigError(f"unknown window kind {window!r}; use one of {', '.join(WINDOW_KINDS)}")
    length = int(length_us or (2500 if roi_size <= 60 else 1500))
    win: dict = {"kind": window}
    if window != "full":
        win["length_us"] = length
    if window == "cbw":
        win.update(rho=1, intervals=1)
    if window == "random":
        win["seed"] = int(seed)
    _lookup(representation)
    return {"roi_size": int(roi_size), "window": win, "representation": representation, "params": dict(params or {})}
