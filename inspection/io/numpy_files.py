"""NumPy event files: ``.npy`` (structured or plain 2-D arrays) and ``.npz``.

Reading
-------
``.npy`` is memory-mapped (``np.load(mmap_mode="r")``), so a large file streams
in chunks without being loaded. Two layouts are understood:

* a **structured** array with fields ``t``/``ts``/``timestamp``, ``x``, ``y`` and
  ``p``/``polarity``/``pol`` (extra fields and padding are ignored), e.g. the
  tonic and expelliarmus conventions;
* a **plain** integer array of shape ``(4, N)`` or ``(N, 4)``. Which row (column)
  is which is given by ``columns`` (e.g. ``"xytp"``, the EDAT24 order); when not
  given it is worked out from the data: the polarity row holds only 0/1/±1, the
  time row is the non-decreasing one, and the other two are ``x`` then ``y``.

Time is microseconds when integer; a floating-point time column is taken as
seconds and rounded to microseconds. Polarity 0/1, ±1 or bool.

``.npz`` archives hold one array per member. The event columns ``t``, ``x``,
``y``, ``p`` (aliases as above) are inflated as they are read, so they stream in
bounded memory like a ``.npy``; the other members — optional ``width``/``height``, ``metadata`` (a JSON string), frames
(``frames_t``, ``frames_images``, ``frames_exposure_us``), IMU (``imu_t``,
``imu_accel``, ``imu_gyro``, ``imu_temperature``) and triggers (``triggers_t``,
``triggers_kind``), small by nature — are read at once. That is exactly what
:class:`NpzWriter` writes. An archive with a single array member is read like a
``.npy`` of that array, but whole (a compressed member cannot be memory-mapped).

``allow_pickle=False`` always: object arrays are refused.

Sensor size: the ``width``/``height`` arguments, else the archive's
``width``/``height``, else the largest ``x``/``y`` plus one (a first pass).

Writing
-------
:class:`NpzWriter` accumulates everything in memory and writes the archive on
``close()``; it refuses more than :data:`NPZ_MAX_EVENTS` events — use ``.h5``
(the evsort HDF5 format) for anything large.
"""

from __future__ import annotations

import json
import os
import tokenize
import zipfile
import zlib
from dataclasses import fields
from pathlib import Path
from typing import Iterator

import numpy as np

from ..errors import FormatError
from ..events import Events, Frames, Imu, RecordingChunk, Triggers, polarity_from_any
from .base import (
    MAX_CHUNK_EVENTS,
    Reader,
    StreamInfo,
    Writer,
    register_reader,
    register_writer,
)
from .seek_points import SEEK_POINT_EVENTS, row_points

NPY_MAGIC = b"\x93NUMPY"
ZIP_MAGIC = b"PK\x03\x04"
#: Largest event count :class:`NpzWriter` accepts (it holds everything in memory).
NPZ_MAX_EVENTS = 50_000_000

_T_NAMES = ("t", "ts", "timestamp", "timestamps")
_X_NAMES = ("x",)
_Y_NAMES = ("y",)
_P_NAMES = ("p", "polarity", "pol", "polarities")

#: what reading an archive member raises when the archive is damaged (CRC, inflate, truncation)
_MEMBER_ERRORS = (ValueError, OSError, EOFError, zipfile.BadZipFile, zlib.error)


def _pick(names, cands):
    for c in cands:
        if c in names:
            return c
    return None


def time_to_us(t: np.ndarray) -> np.ndarray:
    """Integer time as int64 µs; floating-point time taken as seconds and rounded."""
    if t.dtype.kind == "f":
        return np.rint(np.asarray(t, np.float64) * 1e6).astype(np.int64)
    return np.asarray(t).astype(np.int64, copy=False)


def _guess_rows(rows: list[np.ndarray]) -> str:
    """Order of x/y/t/p in four sample rows (see module docs)."""
    probe = [np.asarray(r[: 1 << 16]) for r in rows]
    pol = [i for i, r in enumerate(probe) if r.size and np.isin(r, (-1, 0, 1)).all()]
    mono = [
        i
        for i, r in enumerate(probe)
        if i not in pol[-1:] and (r.size < 2 or (np.diff(r.astype(np.float64)) >= 0).all())
    ]
    if not pol or not mono:
        raise ValueError("cannot tell which row is time and which is polarity")
    ip = pol[-1]
    # the time row is the non-decreasing one with the largest span
    it = max(
        (i for i in mono if i != ip),
        key=lambda i: float(probe[i].max()) - float(probe[i].min()) if probe[i].size else 0,
    )
    rest = [i for i in range(4) if i not in (ip, it)]
    order = [""] * 4
    order[it], order[ip], order[rest[0]], order[rest[1]] = "t", "p", "x", "y"
    return "".join(order)


class _Columns:
    """Uniform access to t/x/y/p of a structured or plain array (memory-mapped or not)."""

    def __init__(self, arr: np.ndarray, columns: str | None):
        self.arr = arr
        names = arr.dtype.names
        if arr.dtype.hasobject:
            raise ValueError("object arrays are not supported")
        if names:
            if arr.ndim != 1:
                raise ValueError(f"structured event array must be 1-D, got shape {arr.shape}")
            fields = [_pick(names, _T_NAMES), _pick(names, _X_NAMES), _pick(names, _Y_NAMES), _pick(names, _P_NAMES)]
            if None in fields:
                raise ValueError(f"structured array needs fields t, x, y, p; it has {', '.join(names)}")
            for f in fields:
                if arr.dtype[f].kind not in "iubf" or arr.dtype[f].shape:
                    raise ValueError(f"field {f!r} must be a number, it is {arr.dtype[f]}")
            self.get = lambda a, b, f=fields: tuple(arr[n][a:b] for n in f)
            self.n = arr.shape[0]
            self.bytes_per_event = arr.dtype.itemsize
            self.layout = "structured"
            return
        if arr.ndim != 2 or 4 not in arr.shape:
            raise ValueError(f"plain event array must have shape (4, N) or (N, 4), got {arr.shape}")
        if arr.dtype.kind not in "iuf":
            raise ValueError(f"plain event array must be numeric, got {arr.dtype}")
        rows_first = arr.shape[0] == 4  # (4, 4) is read as rows, like every (4, N)
        self.n = arr.shape[1] if rows_first else arr.shape[0]
        rows = [arr[i] for i in range(4)] if rows_first else [arr[:, i] for i in range(4)]
        order = columns or _guess_rows(rows)
        if sorted(order) != sorted("xytp"):
            raise ValueError(f"columns must be a permutation of 'xytp', got {order!r}")
        idx = [order.index(c) for c in "txyp"]
        self.order = order
        if rows_first:
            self.get = lambda a, b: tuple(arr[i, a:b] for i in idx)
            self.bytes_per_event = abs(arr.strides[1])  # step between events in the first row
            self.layout = f"rows ({order})"
        else:
            self.get = lambda a, b: tuple(arr[a:b, i] for i in idx)
            self.bytes_per_event = abs(arr.strides[0])  # step between events in the first column
            self.layout = f"columns ({order})"


class _NamedColumns:
    """t/x/y/p held as separate (already loaded) arrays, as in an npz archive."""

    layout = "npz columns"
    bytes_per_event = None

    def __init__(self, members: dict, names: tuple[str, str, str, str]):
        self.cols = [members[n] for n in names]
        self.n = len(self.cols[0])

    def get(self, a: int, b: int):
        return tuple(c[a:b] for c in self.cols)


class _ZipColumns:
    """t/x/y/p as separate ``.npy`` members of a zip archive, inflated as they are read.

    Each member is a stream (``ZipFile.open`` decompresses incrementally), so a
    large archive is read in chunks like a ``.npy``; reading is sequential, and
    going back reopens the members.
    """

    layout = "npz columns (streamed)"
    bytes_per_event = None

    def __init__(self, path: Path, members: dict[str, str], names: tuple[str, str, str, str]):
        self.path = path
        self.members = [members[n] for n in names]
        self._zip = zipfile.ZipFile(path)
        self._open()
        self.n = self._shapes[0]

    def _open(self):
        self._files = []
        self._dtypes = []
        self._shapes = []
        for m in self.members:
            f = self._zip.open(m)
            version = np.lib.format.read_magic(f)
            read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
            shape, fortran, dtype = read(f)
            if len(shape) != 1 or dtype.hasobject or dtype.kind not in "iubf" or dtype.shape:
                raise ValueError(f"member {m} must be a 1-D array of numbers, it is {shape} {dtype}")
            self._files.append(f)
            self._dtypes.append(dtype)
            self._shapes.append(shape[0])
        if len(set(self._shapes)) != 1:
            raise ValueError("members t, x, y, p must be 1-D and of equal length")
        self._pos = 0

    def get(self, a: int, b: int):
        if a < self._pos:
            for f in self._files:
                f.close()
            self._open()
        if a > self._pos:
            self._skip(a - self._pos)
        k = max(0, min(b, self.n) - a)
        out = []
        for f, dt in zip(self._files, self._dtypes):
            arr = np.empty(k, dtype=dt)
            view = memoryview(arr.view(np.uint8).reshape(-1))
            # small reads: zipfile's inflate buffers stay at the piece size, not the chunk size
            pos = 0
            while pos < len(view):
                piece = f.read(min(1 << 20, len(view) - pos))
                if not piece:
                    raise ValueError("archive member ends early (truncated file)")
                view[pos : pos + len(piece)] = piece
                pos += len(piece)
            out.append(arr)
        self._pos = a + k
        return tuple(out)

    def _skip(self, k: int):
        step = MAX_CHUNK_EVENTS
        while k > 0:
            self.get(self._pos, self._pos + min(k, step))
            k -= min(k, step)

    def close(self):
        for f in self._files:
            f.close()
        self._zip.close()


def _max_xy(cols: _Columns, step: int = MAX_CHUNK_EVENTS) -> tuple[int, int]:
    mx = my = -1
    for a in range(0, cols.n, step):
        _, x, y, _ = cols.get(a, a + step)
        if len(x):
            mx = max(mx, int(np.max(x)))
            my = max(my, int(np.max(y)))
    return max(mx, 0), max(my, 0)


def _npy_data_offset(path: Path) -> int:
    with open(path, "rb") as f:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            np.lib.format.read_array_header_1_0(f)
        else:
            np.lib.format.read_array_header_2_0(f)
        return f.tell()


@register_reader
class NumpyReader(Reader):
    """NumPy ``.npy`` (structured or ``(4, N)``/``(N, 4)``) and ``.npz`` event files.

    Parameters
    ----------
    path : path-like
        The file.
    repair : bool
        Drop events that break the event model instead of raising.
    width, height : int, optional
        Sensor size (default: from the archive, else largest coordinate + 1).
    columns : str, optional
        Row/column order of a plain array, a permutation of ``"xytp"``.
    chunk_events : int
        Events per yielded chunk.
    """

    format = "numpy"
    extensions = (".npy", ".npz")
    description = "NumPy .npy (structured / (4,N)) and .npz event arrays"
    has_magic = True

    def __init__(self, path, *, repair: bool = False, width: int | None = None, height: int | None = None,
                 columns: str | None = None, chunk_events: int = MAX_CHUNK_EVENTS):
        super().__init__(path, repair=repair)
        self.chunk_events = max(1, int(chunk_events))
        self._side: dict[str, np.ndarray] = {}
        meta: dict = {}
        with open(self.path, "rb") as f:
            head = f.read(8)
        try:
            if head.startswith(NPY_MAGIC):
                self.kind = "npy"
                arr = np.load(self.path, mmap_mode="r", allow_pickle=False)
                self.data_offset = _npy_data_offset(self.path)
                self._cols = _Columns(arr, columns)
            elif head.startswith(ZIP_MAGIC):
                self.kind = "npz"
                self.data_offset = None
                self._cols, meta, fw, fh = self._open_npz(columns)
                width = fw if width is None else width
                height = fh if height is None else height
            else:
                raise self.error("not a NumPy file (no .npy magic and not a zip archive)", offset=0)
        except FormatError:
            raise
        except (
            ValueError,
            OSError,
            EOFError,
            zipfile.BadZipFile,
            KeyError,
            SyntaxError,
            tokenize.TokenError,
            zlib.error,
            RuntimeError,
            NotImplementedError,
        ) as e:
            # numpy's first line says what is wrong; the rest advises trusting the file
            raise self.error(
                f"cannot read NumPy data: {str(e).splitlines()[0] if str(e) else type(e).__name__}", offset=0
            ) from None
        size_from = "given" if width is not None and height is not None else "largest x/y + 1"
        if width is None or height is None:
            try:
                mx, my = _max_xy(self._cols)
            except _MEMBER_ERRORS as e:  # a damaged archive member shows only when it is read through
                raise self.error(f"cannot read the events of the archive: {e}") from None
            width = mx + 1 if width is None else width
            height = my + 1 if height is None else height
        streams = ["events"]
        if "frames_t" in self._side:
            streams.append("frames")
        if "imu_t" in self._side:
            streams.append("imu")
        if "triggers_t" in self._side:
            streams.append("triggers")
        meta.update({"layout": self._cols.layout, "sensor_size_from": meta.get("sensor_size_from", size_from)})
        self.info = StreamInfo(
            str(self.path), self.format, int(width), int(height), streams, meta, event_count=self._cols.n
        )

    @classmethod
    def sniff(cls, head: bytes, path: Path) -> bool:
        if head.startswith(NPY_MAGIC):
            return True
        if head.startswith(ZIP_MAGIC) and len(head) >= 30:
            name_len = int.from_bytes(head[26:28], "little")
            name = head[30 : 30 + name_len]
            return name.endswith(b".npy")
        return False

    def _open_npz(self, columns):
        with zipfile.ZipFile(self.path) as zf:
            names = {n[: -len(".npy")]: n for n in zf.namelist() if n.endswith(".npy")}
        cols = {_pick(set(names), c) for c in (_T_NAMES, _X_NAMES, _Y_NAMES, _P_NAMES)}
        streamed = None not in cols
        with np.load(self.path, allow_pickle=False) as z:
            # event columns stay in the archive and stream; everything else is small and read now
            members = {n: z[n] for n in z.files if not (streamed and n in cols)}
        if streamed:
            tn, xn, yn, pn = (_pick(set(names), c) for c in (_T_NAMES, _X_NAMES, _Y_NAMES, _P_NAMES))
        meta: dict = {}
        if "metadata" in members:
            try:
                meta = dict(json.loads(str(members.pop("metadata"))))
            except (ValueError, TypeError):
                meta = {}
        w = int(members.pop("width")) if "width" in members else None
        h = int(members.pop("height")) if "height" in members else None
        for k in list(members):
            if k.startswith(("frames_", "imu_", "triggers_")):
                self._side[k] = members.pop(k)
        if streamed:
            return _ZipColumns(self.path, names, (tn, xn, yn, pn)), meta, w, h
        names = set(members)
        tn, xn, yn, pn = (_pick(names, c) for c in (_T_NAMES, _X_NAMES, _Y_NAMES, _P_NAMES))
        if None not in (tn, xn, yn, pn):
            n = len(members[tn])
            if any(np.ndim(members[k]) != 1 or len(members[k]) != n for k in (tn, xn, yn, pn)):
                raise ValueError("members t, x, y, p must be 1-D and of equal length")
            return _NamedColumns(members, (tn, xn, yn, pn)), meta, w, h
        arrays = [k for k in members if np.ndim(members[k]) >= 1]
        if len(arrays) == 1:
            return _Columns(members[arrays[0]], columns), meta, w, h
        raise ValueError(
            f"npz needs members t, x, y, p (or a single event array); it has {', '.join(sorted(members)) or 'none'}"
        )

    def _side_streams(self):
        s = self._side
        fr = im = tr = None
        if "frames_t" in s and len(s["frames_t"]):
            fr = Frames(s["frames_t"], s["frames_images"], s.get("frames_exposure_us"))
        if "imu_t" in s and len(s["imu_t"]):
            im = Imu(s["imu_t"], s["imu_accel"], s["imu_gyro"], s.get("imu_temperature"))
        if "triggers_t" in s and len(s["triggers_t"]):
            tr = Triggers(s["triggers_t"], s["triggers_kind"])
        return fr, im, tr

    # seeking: a token is a row --------------------------------------------------------
    def packet_index(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Seek points of arrays that can be read anywhere (every ``.npy``, loaded ``.npz`` members).

        A point every :data:`~evsort.inspection.io.seek_points.SEEK_POINT_EVENTS` rows, read
        with the row before it: one whose time equals the row before's is left out, so the
        events from a point on are exactly those at or after its time. A streamed
        (compressed) archive has no table: its points come while it is read.
        """
        cols = self._cols
        if isinstance(cols, _ZipColumns) or cols.n == 0:
            return None
        rows = np.arange(0, cols.n, SEEK_POINT_EVENTS, dtype=np.int64)
        t_col = cols.get(0, cols.n)[0]
        try:
            t_at = time_to_us(np.asarray(t_col[rows]))
            t_prev = time_to_us(np.asarray(t_col[np.maximum(rows - 1, 0)]))
        except _MEMBER_ERRORS as e:
            raise self.error(f"cannot read the event times: {e}") from None
        keep = (rows == 0) | (t_at > t_prev)
        return t_at[keep], rows[keep]

    def resume_at(self, token: int) -> None:
        if not 0 <= int(token) < max(self._cols.n, 1):
            raise self.error(f"seek point at row {int(token)} lies outside the {self._cols.n} events")
        self._start_row = int(token)

    def _chunks(self) -> Iterator[RecordingChunk]:
        w, h = self.width, self.height
        cols = self._cols
        step = self.chunk_events
        try:
            fr, im, tr = self._side_streams()
        except (KeyError,) + _MEMBER_ERRORS as e:
            raise self.error(f"incomplete or damaged side stream in the archive: {e}") from None
        start = getattr(self, "_start_row", 0)
        streamed = isinstance(cols, _ZipColumns)
        t_before = None
        for a in range(start, max(cols.n, 1), step):
            try:
                t, x, y, p = cols.get(a, a + step)
            except _MEMBER_ERRORS as e:
                raise self.error(f"cannot read events {a}..{a + step} of the archive: {e}") from None
            p = np.asarray(p)
            if p.dtype != np.bool_ and len(p) and not np.isin(p, (-1, 0, 1)).all():
                bad = int(np.flatnonzero(~np.isin(p, (-1, 0, 1)))[0])
                raise self.error(f"event {a + bad}: polarity {p[bad]!r} is not 0/1/-1", offset=self._offset(a + bad))
            x = np.asarray(x)
            y = np.asarray(y)
            for name, col in (("x", x), ("y", y)):
                if col.dtype.kind == "f" and len(col) and not np.all(np.isfinite(col) & (col == np.floor(col))):
                    bad = int(np.flatnonzero(~(np.isfinite(col) & (col == np.floor(col))))[0])
                    raise self.error(
                        f"event {a + bad}: {name} = {col[bad]!r} is not a whole pixel", offset=self._offset(a + bad)
                    )
            if len(x) and (x.min() < 0 or y.min() < 0):
                bad = int(np.flatnonzero((x < 0) | (y < 0))[0])
                raise self.error(
                    f"event {a + bad}: negative coordinate ({x[bad]}, {y[bad]})", offset=self._offset(a + bad)
                )
            ev = Events(time_to_us(np.asarray(t)), x.astype(np.uint16), y.astype(np.uint16), polarity_from_any(p), w, h)
            extra = {}
            if self.data_offset is not None:
                extra = {
                    "byte_offset": self.data_offset + a * cols.bytes_per_event,
                    "bytes_per_event": cols.bytes_per_event,
                }
            if streamed:
                pts_t, pts_k = row_points(ev.t, t_before)
                extra["resume_points"] = (pts_t, pts_k + a)
            if len(ev):
                t_before = int(ev.t[-1])
            side = (fr, im, tr) if a == start else (None, None, None)
            if start and a == start:  # resumed at a seek point: side data from its first event's time on
                side = tuple(_from_time(s, int(ev.t[0])) if len(ev) else s for s in side)
            yield RecordingChunk(ev, *side, extra)

    def close(self) -> None:
        if isinstance(getattr(self, "_cols", None), _ZipColumns):
            self._cols.close()

    def _offset(self, index: int) -> int | None:
        if self.data_offset is None:
            return None
        return self.data_offset + index * self._cols.bytes_per_event


@register_writer
class NpzWriter(Writer):
    """Write a small recording as ``.npz`` (members ``t, x, y, p, width, height, metadata`` + side streams).

    Everything is held in memory until :meth:`close`; more than
    :data:`NPZ_MAX_EVENTS` events raise :class:`FormatError` (use ``.h5``).
    """

    format = "npz"
    extensions = (".npz",)
    description = "NumPy .npz archive (small recordings; held in memory until closed)"
    streams = ("events", "frames", "imu", "triggers")

    def __init__(
        self, path, width: int, height: int, *, metadata: dict | None = None, max_events: int = NPZ_MAX_EVENTS
    ):
        super().__init__(path, width, height, metadata=metadata)
        self.max_events = int(max_events)
        self._events: list[Events] = []
        self._frames: list[Frames] = []
        self._imu: list[Imu] = []
        self._trig: list[Triggers] = []
        self._n = 0
        self._closed = False

    def write(self, chunk: RecordingChunk | Events) -> None:
        if self._closed:
            raise FormatError(self.path, "writer is closed")
        if isinstance(chunk, Events):
            chunk = RecordingChunk(chunk)
        ev = chunk.events
        if self._n + len(ev) > self.max_events:
            raise FormatError(
                self.path,
                f"more than {self.max_events} events: .npz holds everything in memory; write .h5 (evsort HDF5) instead",
            )
        self._n += len(ev)
        if len(ev):
            self._events.append(ev.copy())
        for lst, s in ((self._frames, chunk.frames), (self._imu, chunk.imu), (self._trig, chunk.triggers)):
            if s is not None and len(s):
                lst.append(s)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        ev = Events.concatenate(self._events, self.width, self.height)
        out = {
            "t": ev.t, "x": ev.x, "y": ev.y, "p": ev.p,
            "width": np.int64(self.width), "height": np.int64(self.height),
            "metadata": np.array(json.dumps(self.metadata, default=str)),
        }
        try:
            fr = Frames.concatenate(self._frames)
        except ValueError as e:
            raise FormatError(self.path, f"frames of different shapes cannot share one .npz ({e}); write .h5") from None
        if fr is not None:
            out["frames_t"], out["frames_images"] = fr.t, fr.images
            if fr.exposure_us is not None:
                out["frames_exposure_us"] = fr.exposure_us
        im = Imu.concatenate(self._imu)
        if im is not None:
            out["imu_t"], out["imu_accel"], out["imu_gyro"] = im.t, im.accel, im.gyro
            if im.temperature is not None:
                out["imu_temperature"] = np.asarray(im.temperature, np.float32)
        tr = Triggers.concatenate(self._trig)
        if tr is not None:
            out["triggers_t"], out["triggers_kind"] = tr.t, tr.kind
        tmp = self.path.with_name(self.path.name + ".part")
        try:
            with open(tmp, "wb") as f:
                np.savez_compressed(f, **out)
            os.replace(tmp, self.path)
        except OSError as e:
            raise FormatError(self.path, f"cannot write: {e.strerror}") from None
        finally:
            if tmp.exists():
                tmp.unlink()
        self._events = self._frames = self._imu = self._trig = []


def _from_time(stream, t_us: int):
    """``stream`` (frames, IMU or triggers, or None) from ``t_us`` on; None when nothing is left."""
    if stream is None:
        return None
    i = int(np.searchsorted(stream.t, t_us, "left"))
    if i >= len(stream.t):
        return None
    return type(stream)(*(None if v is None else v[i:] for v in (getattr(stream, f.name) for f in fields(stream))))
