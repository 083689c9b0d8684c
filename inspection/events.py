"""The columnar event model.

An :class:`Events` holds one contiguous numpy array per field — ``t`` (int64,
microseconds), ``x``/``y`` (uint16, pixels) and ``p`` (int8, -1 or +1) — plus the
sensor size. Kernels take the columns directly; conversions to the structured
arrays of other libraries happen at the edges only.

Frames (DAVIS APS images), IMU samples and trigger events travel beside the
events in a :class:`RecordingChunk`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Sequence

import numba
import numpy as np

from .errors import EvsortError

T_DTYPE = np.dtype(np.int64)
XY_DTYPE = np.dtype(np.uint16)
P_DTYPE = np.dtype(np.int8)

#: tonic's convention: fields x, y, t, p (p as 0/1).
TONIC_DTYPE = np.dtype([("x", "<i2"), ("y", "<i2"), ("t", "<i8"), ("p", "<i1")])
#: Metavision's EventCD: x, y, p (0/1), t.
METAVISION_DTYPE = np.dtype([("x", "<u2"), ("y", "<u2"), ("p", "<i2"), ("t", "<i8")])


class InvalidEventsError(EvsortError):
    """Events break the model's rules (time going backwards, pixel outside the sensor, bad polarity)."""

    def __init__(self, reason: str, index: int):
        self.reason = reason
        self.index = index
        super().__init__(f"event {index}: {reason}")


def _column(a, dtype) -> np.ndarray:
    a = np.asarray(a)
    if a.ndim != 1:
        raise ValueError(f"event columns must be 1-D, got shape {a.shape}")
    return np.ascontiguousarray(a, dtype=dtype)


def polarity_from_any(p) -> np.ndarray:
    """Map polarity given as bool, 0/1 or -1/+1 to int8 -1/+1."""
    p = np.asarray(p)
    if p.dtype == P_DTYPE and (p.size == 0 or (p.min() >= -1 and 0 not in (p.min(), p.max()))):
        return np.ascontiguousarray(p)
    return np.where(p > 0, np.int8(1), np.int8(-1)).astype(P_DTYPE)


@numba.njit(cache=True, nogil=True)
def _first_problem(t, x, y, p, width, height, t_prev):
    """Return (code, index) of the first broken rule, code 0 if none."""
    last = t_prev
    for i in range(t.shape[0]):
        if t[i] < last:
            return 1, i
        last = t[i]
        if x[i] >= width or y[i] >= height:
            return 2, i
        if p[i] != 1 and p[i] != -1:
            return 3, i
    return 0, -1


@numba.njit(cache=True, nogil=True)
def _all_valid(t, x, y, p, width, height, t_prev):
    """True when every rule holds — branch-free reductions the compiler vectorises; the slow search runs only on
    failure."""
    n = t.shape[0]
    if n == 0:
        return True
    bad = 0
    if t[0] < t_prev:
        bad += 1
    for i in range(1, n):
        bad += t[i] < t[i - 1]
    mx = 0
    my = 0
    for i in range(n):
        mx = max(mx, np.int64(x[i]))
        my = max(my, np.int64(y[i]))
    if mx >= width or my >= height:
        return False
    for i in range(n):
        bad += (p[i] != 1) & (p[i] != -1)
    return bad == 0


_PROBLEMS = {1: "timestamp goes backwards", 2: "pixel outside the sensor", 3: "polarity is not -1 or +1"}


@numba.njit(cache=True, nogil=True)
def _valid_mask(t, x, y, p, width, height, t_prev):
    keep = np.empty(t.shape[0], dtype=np.bool_)
    last = t_prev
    for i in range(t.shape[0]):
        ok = t[i] >= last and x[i] < width and y[i] < height and (p[i] == 1 or p[i] == -1)
        keep[i] = ok
        if ok:
            last = t[i]
    return keep


class Events:
    """Columnar events of one sensor.

    Parameters
    ----------
    t : array_like of int64
        Timestamps in microseconds, non-decreasing.
    x, y : array_like of uint16
        Pixel column and row.
    p : array_like of int8
        Polarity, -1 (OFF) or +1 (ON).
    width, height : int
        Sensor size in pixels.

    Notes
    -----
    Columns are stored contiguous with the model's dtypes; arrays that already
    have them are used without copying. Slicing with a ``slice`` returns views.
    """

    __slots__ = ("t", "x", "y", "p", "width", "height")

    def __init__(self, t, x, y, p, width: int, height: int):
        self.t = _column(t, T_DTYPE)
        self.x = _column(x, XY_DTYPE)
        self.y = _column(y, XY_DTYPE)
        self.p = _column(p, P_DTYPE)
        n = self.t.shape[0]
        if not (self.x.shape[0] == self.y.shape[0] == self.p.shape[0] == n):
            raise ValueError("event columns differ in length")
        self.width = int(width)
        self.height = int(height)

    # construction -----------------------------------------------------------------
    @classmethod
    def _trusted(cls, t, x, y, p, width: int, height: int) -> "Events":
        """Wrap columns that already have the model's dtypes and layout (slices of an Events); no checks."""
        e = object.__new__(cls)
        e.t, e.x, e.y, e.p, e.width, e.height = t, x, y, p, width, height
        return e

    @classmethod
    def empty(cls, width: int, height: int) -> "Events":
        return cls(
            np.empty(0, T_DTYPE), np.empty(0, XY_DTYPE), np.empty(0, XY_DTYPE), np.empty(0, P_DTYPE), width, height
        )

    @classmethod
    def concatenate(cls, parts: Sequence["Events"], width: int | None = None, height: int | None = None) -> "Events":
        """Join packets in order; the sensor size is taken from the first part unless given."""
        parts = list(parts)
        if not parts:
            if width is None or height is None:
                raise ValueError("cannot concatenate no events without a sensor size")
            return cls.empty(width, height)
        w = parts[0].width if width is None else width
        h = parts[0].height if height is None else height
        if len(parts) == 1:
            e = parts[0]
            return cls(e.t, e.x, e.y, e.p, w, h)
        return cls(
            np.concatenate([e.t for e in parts]),
            np.concatenate([e.x for e in parts]),
            np.concatenate([e.y for e in parts]),
            np.concatenate([e.p for e in parts]),
            w,
            h,
        )

    @classmethod
    def from_structured(cls, arr: np.ndarray, width: int | None = None, height: int | None = None) -> "Events":
        """Build from a structured array in the tonic, Metavision or dv-processing convention.

        Field names accepted: ``t``/``ts``/``timestamp``, ``x``, ``y``, ``p``/``polarity``/``pol``.
        Polarity given as 0/1 or bool is mapped to -1/+1. A missing sensor size
        is taken as the bounding box of the events.
        """
        names = arr.dtype.names or ()

        def pick(*cands):
            for c in cands:
                if c in names:
                    return arr[c]
            raise ValueError(f"structured array has no field among {cands}; fields are {names}")

        t = pick("t", "ts", "timestamp")
        x = pick("x")
        y = pick("y")
        p = polarity_from_any(pick("p", "polarity", "pol"))
        if width is None:
            width = int(x.max()) + 1 if len(x) else 0
        if height is None:
            height = int(y.max()) + 1 if len(y) else 0
        return cls(t, x, y, p, width, height)

    @classmethod
    def from_dv(cls, store) -> "Events":
        """Build from a dv-processing ``EventStore`` (needs ``dv_processing``)."""
        arr = store.numpy()
        res = store.getResolution() if hasattr(store, "getResolution") else None
        w, h = (res if res is not None else (None, None))
        return cls.from_structured(arr, w, h)

    # conversion -------------------------------------------------------------------
    def to_structured(self, style: str = "tonic") -> np.ndarray:
        """Return a structured array: ``style`` is ``"tonic"`` or ``"metavision"`` (p as 0/1)."""
        dtype = {"tonic": TONIC_DTYPE, "metavision": METAVISION_DTYPE}.get(style)
        if dtype is None:
            raise ValueError(f"unknown structured style {style!r}; use 'tonic' or 'metavision'")
        out = np.empty(len(self), dtype=dtype)
        out["t"] = self.t
        out["x"] = self.x
        out["y"] = self.y
        out["p"] = self.p > 0
        return out

    def to_dv(self):
        """Return a dv-processing ``EventStore`` (needs ``dv_processing``)."""
        import dv_processing as dv

        store = dv.EventStore()
        for t, x, y, p in zip(self.t.tolist(), self.x.tolist(), self.y.tolist(), (self.p > 0).tolist()):
            store.push_back(t, x, y, p)
        return store

    # access -----------------------------------------------------------------------
    def __len__(self) -> int:
        return self.t.shape[0]

    def __getitem__(self, key) -> "Events":
        if isinstance(key, (int, np.integer)):
            key = slice(int(key), int(key) + 1 if int(key) != -1 else None)
        if isinstance(key, slice) and key.step in (None, 1):
            # a contiguous slice of contiguous columns stays contiguous: no checks needed
            return Events._trusted(self.t[key], self.x[key], self.y[key], self.p[key], self.width, self.height)
        return Events(self.t[key], self.x[key], self.y[key], self.p[key], self.width, self.height)

    def __repr__(self) -> str:
        span = f", t=[{self.t[0]}, {self.t[-1]}] us" if len(self) else ""
        return f"Events(n={len(self)}, sensor={self.width}x{self.height}{span})"

    def __eq__(self, other) -> bool:
        if not isinstance(other, Events):
            return NotImplemented
        return (
            self.sensor_size == other.sensor_size
            and np.array_equal(self.t, other.t)
            and np.array_equal(self.x, other.x)
            and np.array_equal(self.y, other.y)
            and np.array_equal(self.p, other.p)
        )

    __hash__ = None

    @property
    def sensor_size(self) -> tuple[int, int]:
        return (self.width, self.height)

    @property
    def t_start(self) -> int | None:
        return int(self.t[0]) if len(self) else None

    @property
    def t_end(self) -> int | None:
        return int(self.t[-1]) if len(self) else None

    @property
    def duration_us(self) -> int:
        return int(self.t[-1] - self.t[0]) if len(self) else 0

    def time_slice(self, t0: int | None = None, t1: int | None = None) -> "Events":
        """Events with ``t0 <= t < t1`` (views; needs sorted time)."""
        i0 = 0 if t0 is None else int(np.searchsorted(self.t, t0, side="left"))
        i1 = len(self) if t1 is None else int(np.searchsorted(self.t, t1, side="left"))
        return self[i0:i1]

    def copy(self) -> "Events":
        return Events(self.t.copy(), self.x.copy(), self.y.copy(), self.p.copy(), self.width, self.height)

    def with_sensor(self, width: int, height: int) -> "Events":
        return Events(self.t, self.x, self.y, self.p, width, height)

    # validation -------------------------------------------------------------------
    def first_problem(self, t_prev: int = np.iinfo(np.int64).min) -> tuple[str, int] | None:
        """Return ``(reason, index)`` of the first event that breaks the model's rules, or None."""
        if _all_valid(self.t, self.x, self.y, self.p, self.width, self.height, np.int64(t_prev)):
            return None
        code, i = _first_problem(self.t, self.x, self.y, self.p, self.width, self.height, np.int64(t_prev))
        return None if code == 0 else (_PROBLEMS[code], int(i))

    def validate(self, t_prev: int = np.iinfo(np.int64).min) -> "Events":
        """Raise :class:`InvalidEventsError` at the first broken rule; return self otherwise."""
        prob = self.first_problem(t_prev)
        if prob is not None:
            raise InvalidEventsError(*prob)
        return self

    def valid_mask(self, t_prev: int = np.iinfo(np.int64).min) -> np.ndarray:
        """Boolean mask of events that keep the rules (a time step back drops that event only)."""
        return _valid_mask(self.t, self.x, self.y, self.p, self.width, self.height, np.int64(t_prev))


@dataclass
class Frames:
    """Intensity frames (DAVIS APS) with their timestamps.

    ``images`` has shape ``(n, height, width)`` (grey) or ``(n, height, width, 3)``;
    ``t`` is the frame's timestamp (exposure start where the source tells it);
    ``exposure_us`` the exposure time when known.
    """

    t: np.ndarray
    images: np.ndarray
    exposure_us: np.ndarray | None = None

    def __post_init__(self):
        self.t = np.ascontiguousarray(self.t, dtype=T_DTYPE)
        self.images = np.asarray(self.images)
        if self.images.shape[0] != self.t.shape[0]:
            raise ValueError("frames: one timestamp per image required")
        if self.exposure_us is not None:
            self.exposure_us = np.ascontiguousarray(self.exposure_us, dtype=T_DTYPE)

    def __len__(self) -> int:
        return self.t.shape[0]

    @classmethod
    def concatenate(cls, parts: Iterable["Frames"]) -> "Frames | None":
        parts = [f for f in parts if f is not None and len(f)]
        if not parts:
            return None
        exp = None
        if all(f.exposure_us is not None for f in parts):
            exp = np.concatenate([f.exposure_us for f in parts])
        return cls(np.concatenate([f.t for f in parts]), np.concatenate([f.images for f in parts]), exp)


@dataclass
class Imu:
    """IMU samples: accelerometer in g, gyroscope in deg/s, temperature in °C."""

    t: np.ndarray
    accel: np.ndarray
    gyro: np.ndarray
    temperature: np.ndarray | None = None

    def __post_init__(self):
        self.t = np.ascontiguousarray(self.t, dtype=T_DTYPE)
        self.accel = np.asarray(self.accel, dtype=np.float32).reshape(-1, 3)
        self.gyro = np.asarray(self.gyro, dtype=np.float32).reshape(-1, 3)

    def __len__(self) -> int:
        return self.t.shape[0]

    @classmethod
    def concatenate(cls, parts: Iterable["Imu"]) -> "Imu | None":
        parts = [f for f in parts if f is not None and len(f)]
        if not parts:
            return None
        temp = None
        if all(f.temperature is not None for f in parts):
            temp = np.concatenate([f.temperature for f in parts])
        return cls(
            np.concatenate([f.t for f in parts]),
            np.concatenate([f.accel for f in parts]),
            np.concatenate([f.gyro for f in parts]),
            temp,
        )


@dataclass
class Triggers:
    """External trigger events: timestamp and a source-specific kind code (e.g. rising/falling edge)."""

    t: np.ndarray
    kind: np.ndarray

    def __post_init__(self):
        self.t = np.ascontiguousarray(self.t, dtype=T_DTYPE)
        self.kind = np.ascontiguousarray(self.kind, dtype=np.int16)

    def __len__(self) -> int:
        return self.t.shape[0]

    @classmethod
    def concatenate(cls, parts: Iterable["Triggers"]) -> "Triggers | None":
        parts = [f for f in parts if f is not None and len(f)]
        if not parts:
            return None
        return cls(np.concatenate([f.t for f in parts]), np.concatenate([f.kind for f in parts]))


@dataclass
class RecordingChunk:
    """One piece of a recording as a reader yields it: events plus whatever else the file carries."""

    events: Events
    frames: Frames | None = None
    imu: Imu | None = None
    triggers: Triggers | None = None
    extra: dict = field(default_factory=dict)
