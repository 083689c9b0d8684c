"""Input checks shared by the representation functions."""

from __future__ import annotations

import numpy as np

from evsort.inspection.errors import ConfigError
from evsort.inspection.events import Events
from evsort.inspection.objects import ObjectSample


def as_events(events, who: str) -> tuple[Events, tuple[int, int] | None]:
    """``(events, window)`` from an :class:`Events` or an :class:`ObjectSample` (its windowed events and window).

    Anything else is a :class:`ConfigError` naming the function and what it got.
    """
    if isinstance(events, ObjectSample):
        return events.windowed_events(), events.window_us
    if isinstance(events, Events):
        return events, None
    what = type(events).__name__
    if isinstance(events, np.ndarray):
        what += f" of shape {events.shape} and dtype {events.dtype}"
    raise ConfigError(f"{who}: expected Events (or an ObjectSample), got {what}; "
                      "wrap arrays with Events(t, x, y, p, width, height) or Events.from_structured")


def positive(who: str, **values) -> None:
    """Raise ConfigError unless every value is > 0."""
    for name, v in values.items():
        if v is None or not v > 0:
            raise ConfigError(f"{who}: {name} must be > 0, got {v}")


def span(ev: Events, window: tuple[int, int] | None, t_start, t_end, who: str) -> tuple[int, int]:
    """``(t0, t1)``: given bounds, else the sample's window, else the first and last event (``(0, 0)`` when empty)."""
    t0 = t_start if t_start is not None else (window[0] if window is not None else (int(ev.t[0]) if len(ev) else 0))
    t1 = t_end if t_end is not None else (window[1] if window is not None else (int(ev.t[-1]) if len(ev) else t0))
    t0, t1 = int(t0), int(t1)
    if t1 < t0:
        raise ConfigError(f"{who}: t_end {t1} is before t_start {t0}")
    return t0, t1


def reference_time(ev: Events, window: tuple[int, int] | None, t_ref, who: str) -> int:
    """The read-out time: given, else the window's end, else the last event (0 when empty)."""
    if t_ref is not None:
        return int(t_ref)
    if window is not None:
        return int(window[1])
    return int(ev.t[-1]) if len(ev) else 0
