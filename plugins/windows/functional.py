"""Window selection on an object sample's events: contrast-based (CBW), random and full windows.

All windows are half-open spans ``(t0, t1)`` in absolute µs (``t0 <= t < t1``), the
same convention as :attr:`ObjectSample.window_us` and :meth:`Events.time_slice`.
The span searched is the sample's fully-visible span when it has one, else the
span of its events (:func:`sample_span`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from evsort.inspection.errors import ConfigError
from evsort.inspection.events import Events
from evsort.inspection.objects import ObjectSample

from ._contrast import Grid, contrast_curve_kernel, scratch_for

__all__ = ["CBWResult", "cbw", "contrast_curve", "full_window", "random_window", "sample_span", "select_window"]

#: The paper's window lengths T (µs): balls, beans.
PAPER_WINDOW_US = {"balls": 2500, "beans": 1500}


@dataclass
class CBWResult:
    """What contrast-based windowing found.

    Attributes
    ----------
    windows : list of (int, int)
        The best window ``(t0, t1)`` of each of the ``N`` intervals, in time order.
    starts : list of ndarray, int64
        Per interval, the start time of every window position tried.
    contrast : list of ndarray, int64
        Per interval, the contrast (paper's Eq. 4) of every position, same length as ``starts``.
    intervals : list of (int, int)
        The ``N`` equal intervals of the searched span.
    window_us, rho, step_us : int
        The parameters used.
    """

    windows: list[tuple[int, int]]
    starts: list[np.ndarray]
    contrast: list[np.ndarray]
    intervals: list[tuple[int, int]]
    window_us: int
    rho: int
    step_us: int
    best_contrast: list[int] = field(default_factory=list)

    @property
    def best(self) -> tuple[int, int]:
        """The window of highest contrast over all intervals (the first one on ties)."""
        k = int(np.argmax(self.best_contrast)) if self.best_contrast else 0
        return self.windows[k]


def _check_events(events, who: str) -> Events:
    if isinstance(events, ObjectSample):
        return events.events
    if not isinstance(events, Events):
        raise ConfigError(f"{who}: expected Events or an ObjectSample, got {type(events).__name__}")
    return events


def _check_positive(who: str, **values) -> None:
    for name, v in values.items():
        if int(v) < 1:
            raise ConfigError(f"{who}: {name} must be at least 1, got {v}")


def sample_span(sample: ObjectSample | Events) -> tuple[int, int]:
    """The span a window is searched in: the fully-visible span, else ``(first event, last event + 1)``.

    An empty sample without a fully-visible span gives ``(t_start_us, t_end_us + 1)``
    (``(0, 1)`` for bare empty events).
    """
    if isinstance(sample, ObjectSample):
        if sample.fully_visible_us is not None:
            a, b = sample.fully_visible_us
            return int(a), int(max(b, a + 1))
        ev = sample.events
        if len(ev):
            return int(ev.t[0]), int(ev.t[-1]) + 1
        return int(sample.t_start_us), int(max(sample.t_end_us, sample.t_start_us)) + 1
    ev = _check_events(sample, "sample_span")
    if len(ev):
        return int(ev.t[0]), int(ev.t[-1]) + 1
    return 0, 1


def _positions(a: int, b: int, window_us: int, step_us: int) -> np.ndarray:
    """Window starts ``a, a+step, ...`` whose window ends by ``b``; only ``a`` when the span is shorter than T."""
    n = max(1, (b - a - window_us) // step_us + 1)
    return a + step_us * np.arange(n, dtype=np.int64)


def contrast_curve(events: Events, span: tuple[int, int], *, window_us: int = 2500, rho: int = 1,
                   step_us: int = 50) -> tuple[np.ndarray, np.ndarray]:
    """Contrast of every position of a window of length ``window_us`` sliding by ``step_us`` over ``span``.

    Parameters
    ----------
    events : Events
        ROI events (sorted by time).
    span : (int, int)
        ``(a, b)``, µs: windows start at ``a, a + step, ...`` and end by ``b``
        (one window at ``a`` when ``b - a < window_us``).
    window_us : int
        Window length T.
    rho : int
        Neighbourhood radius: events within ``rho`` pixels in x and in y are neighbours.
    step_us : int
        Slide step.

    Returns
    -------
    starts : ndarray, int64, shape (n_positions,)
        Window start times.
    contrast : ndarray, int64, shape (n_positions,)
        Number of events in the window with an opposite-polarity neighbour in the same window.
    """
    ev = _check_events(events, "contrast_curve")
    _check_positive("contrast_curve", window_us=window_us, step_us=step_us)
    if int(rho) < 0:
        raise ConfigError(f"contrast_curve: rho must be >= 0, got {rho}")
    a, b = int(span[0]), int(span[1])
    starts = _positions(a, b, int(window_us), int(step_us))
    counts = np.zeros(starts.shape[0], dtype=np.int64)
    if len(ev):  # the kernel cuts the events to the windows itself
        grid = Grid(int(ev.width), int(ev.height), int(rho), int(window_us), a, int(step_us), int(starts.shape[0]))
        contrast_curve_kernel(ev.t, ev.x, ev.y, ev.p, grid, scratch_for(len(ev), grid), counts)
    return starts, counts


def cbw(events: ObjectSample | Events, span: tuple[int, int] | None = None, *, window_us: int = 2500,
        n_intervals: int = 1, rho: int = 1, step_us: int = 50) -> CBWResult:
    """Contrast-based windowing (the paper's §3.3): the window of highest contrast in each of N equal intervals.

    Parameters
    ----------
    events : ObjectSample or Events
        A sample (its fully-visible span is searched) or bare ROI events.
    span : (int, int), optional
        The span to search; default :func:`sample_span`.
    window_us : int
        Window length T (paper: 2500 balls, 1500 beans).
    n_intervals : int
        N (paper: 1).
    rho : int
        Neighbourhood radius ρ (paper: 1).
    step_us : int
        Slide step of the window (the paper does not say; 50 µs resolves a 2.5 ms window finely).

    Returns
    -------
    CBWResult
        Best window per interval and the contrast curves. Ties go to the earliest position.
    """
    ev = _check_events(events, "cbw")
    _check_positive("cbw", window_us=window_us, step_us=step_us, n_intervals=n_intervals)
    a, b = sample_span(events) if span is None else (int(span[0]), int(span[1]))
    if b <= a:
        raise ConfigError(f"cbw: empty span ({a}, {b})")
    edges = [a + (b - a) * k // int(n_intervals) for k in range(int(n_intervals) + 1)]
    res = CBWResult([], [], [], [], int(window_us), int(rho), int(step_us))
    for k in range(int(n_intervals)):
        lo, hi = edges[k], max(edges[k + 1], edges[k] + 1)
        starts, counts = contrast_curve(ev, (lo, hi), window_us=window_us, rho=rho, step_us=step_us)
        j = int(np.argmax(counts))
        res.intervals.append((lo, hi))
        res.starts.append(starts)
        res.contrast.append(counts)
        res.windows.append((int(starts[j]), int(starts[j]) + int(window_us)))
        res.best_contrast.append(int(counts[j]))
    return res


def random_window(span: tuple[int, int] | ObjectSample, *, window_us: int = 2500,
                  seed: int | np.random.Generator | None = 0) -> tuple[int, int]:
    """A window of length ``window_us`` at a uniformly random start inside ``span`` (the paper's baseline).

    ``span`` may be a sample (its :func:`sample_span`). The start is an integer µs in
    ``[a, b - window_us]`` (``a`` when the span is shorter than the window).
    """
    _check_positive("random_window", window_us=window_us)
    a, b = sample_span(span) if isinstance(span, (ObjectSample, Events)) else (int(span[0]), int(span[1]))
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    last = max(a, b - int(window_us))
    t0 = int(rng.integers(a, last + 1))
    return t0, t0 + int(window_us)


def full_window(span: tuple[int, int] | ObjectSample) -> tuple[int, int]:
    """The whole span (a sample's :func:`sample_span`)."""
    if isinstance(span, (ObjectSample, Events)):
        return sample_span(span)
    return int(span[0]), int(span[1])


def select_window(sample: ObjectSample, method: str = "cbw", **params) -> tuple[int, int]:
    """One window for ``sample`` by ``method`` (``"cbw"``, ``"random"`` or ``"full"``); ``params`` go to that function.

    For CBW with several intervals this is the best window over all of them.
    """
    if method == "cbw":
        return cbw(sample, **params).best
    if method == "random":
        return random_window(sample, **params)
    if method == "full":
        return full_window(sample)
    raise ConfigError(f"unknown window method {method!r}; choose one of 'cbw', 'random', 'full'")
