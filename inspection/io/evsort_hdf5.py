"""evsort's own HDF5 format: chunked, compressed, appendable event recordings.

Layout (``.h5`` / ``.hdf5``)::

    /                      attrs: format="evsort-events", version=1, width, height,
                                  metadata (JSON text), event_count, t_start, t_end
    /events/t              int64  µs        (N,)
    /events/x, /events/y   uint16 pixels    (N,)   row 0 at the top
    /events/p              int8   -1 / +1   (N,)
    /frames/t              int64  (F,)       exposure start
    /frames/images         uint8/uint16 (F, H, W[, C])
    /frames/exposure_us    int64  (F,)       (optional)
    /imu/t, /imu/accel (M, 3) g, /imu/gyro (M, 3) °/s, /imu/temperature (M,) °C
    /triggers/t, /triggers/kind (int16)

Every dataset is resizable, chunked (:data:`EVENT_CHUNK` events per chunk) and
compressed with gzip + shuffle, with a Fletcher-32 checksum per chunk — filters
every HDF5 build has, so any HDF5 tool reads the files with no plugin. Files use
the HDF5 1.10 file format (:data:`LIBVER`), whose metadata blocks all carry
checksums, and keep text attributes as fixed-length strings (out of the
unchecksummed global heap): damage anywhere is a read error libhdf5 reports,
not a crash (``docs/formats.md``). Files of the HDF5 0 format (evsort before
this, other tools) are walked by :mod:`~evsort.inspection.io.hdf5_guard` in a
child process first. The writer appends chunk by chunk (buffering small
writes) and the reader streams by slicing, so neither holds a whole recording
in memory.

Prophesee's HDF5 files also end in ``.h5``/``.hdf5``; this format is recognised
by its root attribute ``format="evsort-events"``, never by the extension.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Iterator

import numpy as np

from ..errors import FormatError
from ..events import Events, Frames, Imu, RecordingChunk, Triggers
from . import hdf5_guard
from .base import (
    MAX_CHUNK_EVENTS,
    Reader,
    StreamInfo,
    Writer,
    register_reader,
    register_writer,
)
from .hdf5_guard import CorruptHdf5Error

HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
FORMAT_NAME = "evsort-events"
FORMAT_VERSION = 1
#: Events per HDF5 chunk (and per buffered write).
EVENT_CHUNK = 1 << 18
#: HDF5 chunk cache of each data set a reader opens: one chunk of /events/t (2 MiB, which the default 1 MiB cannot
#: hold, so 64 k-event slices inflated it four times) and a little room. Each column has a cache of its own, so a
#: reader keeps ~8 MiB of them at most; 16 MiB each grew the reader's memory with the file by up to 64 MiB.
READ_CACHE_BYTES = EVENT_CHUNK * 8 + (64 << 10)
#: HDF5 file-format bounds of written files: the 1.10 format, the first with checksums on all metadata.
LIBVER = ("v110", "v110")
_EVENT_FIELDS = (("t", np.int64), ("x", np.uint16), ("y", np.uint16), ("p", np.int8))


def _h5py():
    import h5py

    return h5py


def is_evsort_hdf5(path) -> bool:
    """Whether ``path`` is an HDF5 file with evsort's root attribute.

    Raises
    ------
    CorruptHdf5Error
        libhdf5 crashed or hung on the file's structure (so nothing else may open it in this process).
    """
    try:
        with open(path, "rb") as f:
            if f.read(8) != HDF5_SIGNATURE:
                return False
        layout = hdf5_guard.inspect(path, partial=True)  # a damaged file of ours is still ours: the reader says why
    except CorruptHdf5Error:
        raise
    except (OSError, FormatError):  # an HDF5 file libhdf5 cannot read is "not mine"; detection says what it is
        return False
    return layout.root_attr_text("format") == FORMAT_NAME


@register_reader
class EvsortHdf5Reader(Reader):
    """Reader of the evsort HDF5 format (see module docs).

    Parameters
    ----------
    path : path-like
        The file.
    repair : bool
        Drop events that break the event model instead of raising.
    chunk_events : int
        Events per yielded chunk.
    """

    format = "evsort-hdf5"
    extensions = (".h5", ".hdf5")
    description = "evsort HDF5 (chunked, gzip; events, frames, IMU, triggers)"
    has_magic = True

    def __init__(self, path, *, repair: bool = False, chunk_events: int = MAX_CHUNK_EVENTS):
        super().__init__(path, repair=repair)
        self.chunk_events = max(1, int(chunk_events))
        with open(self.path, "rb") as f:
            if f.read(8) != HDF5_SIGNATURE:
                raise self.error("not an HDF5 file (bad signature)", offset=0)
        # The whole structure first, where a libhdf5 crash on corrupt metadata cannot kill this process.
        self._layout = hdf5_guard.inspect(self.path)
        try:
            # a chunk cache that holds one HDF5 chunk of every event column: a reader asked for smaller
            # chunks (the window's threads) then inflates each HDF5 chunk once, not once per slice
            self._h = _h5py().File(self.path, "r", rdcc_nbytes=READ_CACHE_BYTES)
        except OSError as e:
            raise self.error(f"cannot open HDF5 file: {e}") from None
        try:
            self.info = self._read_info()
        except Exception as e:
            self._h.close()
            raise (e if isinstance(e, FormatError) else self.error(f"corrupt HDF5 file: {e}")) from None

    def _read_info(self) -> StreamInfo:
        h = self._h
        fmt = h.attrs.get("format")
        if isinstance(fmt, bytes):
            fmt = fmt.decode()
        if fmt != FORMAT_NAME:
            raise self.error(
                f"HDF5 file without the evsort root attribute format={FORMAT_NAME!r} (another HDF5 layout?)"
            )
        version = int(h.attrs.get("version", 0))
        if version > FORMAT_VERSION:
            raise self.error(
                f"evsort HDF5 version {version} is newer than this reader ({FORMAT_VERSION}); update evsort"
            )
        if "events" not in h:
            raise self.error("missing group /events")
        g = h["events"]
        n = None
        for name, dt in _EVENT_FIELDS:
            if name not in g:
                raise self.error(f"missing dataset /events/{name}")
            d = g[name]
            if d.ndim != 1 or np.dtype(d.dtype) != np.dtype(dt):
                raise self.error(f"/events/{name} must be 1-D {np.dtype(dt)}, is {d.dtype} {d.shape}")
            if n is None:
                n = d.shape[0]
            elif d.shape[0] != n:
                raise self.error(f"/events/{name} has {d.shape[0]} values, /events/t has {n}")
        try:
            meta = json.loads(h.attrs.get("metadata", "{}"))
        except (TypeError, ValueError):
            raise self.error("root attribute 'metadata' is not JSON") from None
        for key in ("width", "height"):
            if key not in h.attrs:
                raise self.error(f"root attribute {key!r} is missing")
        for s in ("frames", "imu", "triggers"):
            if s in h and "t" not in h[s]:
                raise self.error(f"group /{s} has no dataset 't'")
        # every dataset the reader slices must hold what its shape claims (a flipped dataspace can claim 2**33 rows)
        for name in self._layout.datasets:
            if name.startswith(("/events/", "/frames/", "/imu/", "/triggers/")):
                self._layout.require_written(name)
        streams = ["events"] + [s for s in ("frames", "imu", "triggers") if s in h and len(h[s]["t"])]
        count = h.attrs.get("event_count")
        if count is not None and int(count) != n:
            raise self.error(f"root attribute event_count={int(count)} but /events/t holds {n} events")
        t0, t1 = h.attrs.get("t_start"), h.attrs.get("t_end")
        dur = int(t1) - int(t0) if t0 is not None and t1 is not None and n else None
        if dur is not None and dur < 0:
            raise self.error(f"root attributes t_start={int(t0)} > t_end={int(t1)}")
        return StreamInfo(str(self.path), self.format, int(h.attrs["width"]), int(h.attrs["height"]), streams,
                          meta if isinstance(meta, dict) else {"metadata": meta}, event_count=int(n), duration_us=dur)

    @classmethod
    def sniff(cls, head: bytes, path: Path) -> bool:
        return head.startswith(HDF5_SIGNATURE) and is_evsort_hdf5(path)

    def close(self) -> None:
        h = getattr(self, "_h", None)
        if h is not None:
            h.close()
            self._h = None

    def _side(self, name: str):
        h = self._h
        if name not in h or not len(h[name]["t"]):
            return None
        return h[name]

    def _take(self, name: str, i0: int, i1: int):
        g = self._h[name]
        if i1 <= i0:
            return None
        t = g["t"][i0:i1]
        if name == "frames":
            exp = g["exposure_us"][i0:i1] if "exposure_us" in g else None
            return Frames(t, g["images"][i0:i1], exp)
        if name == "imu":
            temp = g["temperature"][i0:i1] if "temperature" in g else None
            return Imu(t, g["accel"][i0:i1], g["gyro"][i0:i1], temp)
        return Triggers(t, g["kind"][i0:i1])

    # seeking: a token is an event index -------------------------------------------------
    #: events between the seek points handed on while reading
    SEEK_POINT_EVENTS = 1 << 15

    def resume_points(self, chunk: RecordingChunk) -> tuple[np.ndarray, np.ndarray] | None:
        ev = chunk.events
        if not len(ev):
            return None
        k = np.arange(0, len(ev), self.SEEK_POINT_EVENTS, dtype=np.int64)
        return ev.t[k].astype(np.int64), k + int(chunk.extra.get("event_index", 0))

    def resume_at(self, token: int) -> None:
        n = self._h["events"]["t"].shape[0] if self._h is not None else 0
        if not 0 <= int(token) < max(n, 1):
            raise self.error(f"seek point /events[{int(token)}] lies outside the {n} events")
        self._start_index = int(token)

    def _chunks(self) -> Iterator[RecordingChunk]:
        if self._h is None:
            raise self.error("reader is closed")
        g = self._h["events"]
        n = g["t"].shape[0]
        start = getattr(self, "_start_index", 0)
        w, h = self.width, self.height
        try:
            side = {s: self._side(s) for s in ("frames", "imu", "triggers")}
            side_t = {s: (d["t"][:] if d is not None else None) for s, d in side.items()}
        except (OSError, RuntimeError, KeyError, ValueError, TypeError) as e:
            raise self.error(f"cannot read data (corrupt or truncated file?): {e}") from None
        side_pos = {s: 0 for s in side}
        if start:  # resumed at a seek point: side data from its first event's time on
            t_start = int(g["t"][start])
            side_pos = {s: int(np.searchsorted(ts, t_start, "left")) if ts is not None else 0
                        for s, ts in side_t.items()}
        step = self.chunk_events
        try:
            # the datasets opened once: each holds its own chunk cache
            cols = [g[name] for name in ("t", "x", "y", "p")]
            for a in range(start, max(n, 1), step):
                b = min(n, a + step)
                ev = Events(*(c[a:b] for c in cols), w, h)
                last = b >= n
                parts = {}
                for s, ts in side_t.items():
                    if ts is None:
                        continue
                    i1 = len(ts) if last else int(np.searchsorted(ts, ev.t[-1], "right")) if len(ev) else side_pos[s]
                    parts[s] = self._take(s, side_pos[s], i1)
                    side_pos[s] = max(side_pos[s], i1)
                yield RecordingChunk(ev, parts.get("frames"), parts.get("imu"), parts.get("triggers"),
                                     extra={"event_index": a})
        except (OSError, RuntimeError, KeyError, ValueError, TypeError) as e:
            raise self.error(f"cannot read data (corrupt or truncated file?): {e}") from None

    def _raise_at(self, chunk: RecordingChunk, reason: str, index: int):
        ev = chunk.events
        i = int(chunk.extra.get("event_index", 0)) + index
        raise self.error(f"/events[{i}]: {reason} (t={int(ev.t[index])} us, x={int(ev.x[index])}, "
                         f"y={int(ev.y[index])}, sensor {ev.width}x{ev.height}); use --repair to drop such events")


@register_writer
class EvsortHdf5Writer(Writer):
    """Appendable writer of the evsort HDF5 format.

    Parameters
    ----------
    path : path-like
        Output file (replaced if it exists).
    width, height : int
        Sensor size.
    metadata : dict, optional
        Stored as JSON in the root attribute ``metadata``.
    compression : {"gzip", "lzf", None}
        Dataset filter; gzip (default) is readable by every HDF5 build.
    """

    format = "evsort-hdf5"
    extensions = (".h5", ".hdf5")
    description = "evsort HDF5 (chunked, gzip; events, frames, IMU, triggers)"
    streams = ("events", "frames", "imu", "triggers")

    def __init__(
        self, path, width: int, height: int, *, metadata: dict | None = None, compression: str | None = "gzip"
    ):
        super().__init__(path, width, height, metadata=metadata)
        if compression not in ("gzip", "lzf", None):
            raise FormatError(self.path, f"unknown compression {compression!r}; use gzip, lzf or none")
        # Fletcher-32 on every chunk: damage to a chunk is a read error even without compression.
        self._filters = {"compression": compression, "shuffle": compression is not None, "fletcher32": True}
        if compression == "gzip":
            self._filters["compression_opts"] = 1
        hdf5_guard.forget(self.path)
        try:
            # HDF5 1.10 file format (superblock 3, object header 2, extensible-array chunk index): every
            # metadata block carries a checksum libhdf5 verifies, so a corrupt file is an error, not a crash.
            # Readable by HDF5 >= 1.10 (2017) and every h5py since 2.8.
            self._h = _h5py().File(self.path, "w", libver=LIBVER)
        except OSError as e:
            raise FormatError(self.path, f"cannot create HDF5 file: {e}") from None
        h = self._h
        # Fixed-length strings: variable-length ones live in the global heap, which has no checksum.
        h.attrs["format"] = np.bytes_(FORMAT_NAME)
        h.attrs["version"] = FORMAT_VERSION
        h.attrs["width"] = self.width
        h.attrs["height"] = self.height
        h.attrs["metadata"] = np.bytes_(json.dumps(self.metadata, default=str, ensure_ascii=True))
        g = h.create_group("events")
        for name, dt in _EVENT_FIELDS:
            g.create_dataset(name, shape=(0,), maxshape=(None,), dtype=dt, chunks=(EVENT_CHUNK,), **self._filters)
        self._pending: list[Events] = []
        self._n_pending = 0
        self._count = 0
        self._t_start: int | None = None
        self._t_end: int | None = None

    # helpers ------------------------------------------------------------------------
    def _append(self, ds, values: np.ndarray) -> None:
        n0 = ds.shape[0]
        ds.resize(n0 + len(values), axis=0)
        ds[n0:] = values

    def _dataset(self, group: str, name: str, like: np.ndarray):
        g = self._h.require_group(group)
        if name not in g:
            shape = (0,) + like.shape[1:]
            rows = max(1, min(EVENT_CHUNK, (1 << 20) // max(1, like[0:1].nbytes or 1)))
            g.create_dataset(name, shape=shape, maxshape=(None,) + like.shape[1:], dtype=like.dtype,
                             chunks=(rows,) + like.shape[1:], **self._filters)
        ds = g[name]
        if ds.shape[1:] != like.shape[1:]:
            raise FormatError(self.path, f"/{group}/{name}: shape {like.shape[1:]} differs from earlier {ds.shape[1:]}")
        return ds

    def _flush(self) -> None:
        if not self._pending:
            return
        ev = Events.concatenate(self._pending, self.width, self.height)
        g = self._h["events"]
        for name, _ in _EVENT_FIELDS:
            self._append(g[name], getattr(ev, name))
        self._pending = []
        self._n_pending = 0

    # Writer API -----------------------------------------------------------------------
    def write(self, chunk: RecordingChunk | Events) -> None:
        if self._h is None:
            raise FormatError(self.path, "writer is closed")
        if isinstance(chunk, Events):
            chunk = RecordingChunk(chunk)
        ev = chunk.events
        if len(ev):
            if self._t_start is None:
                self._t_start = int(ev.t[0])
            self._t_end = int(ev.t[-1])
            self._count += len(ev)
            self._pending.append(ev.copy() if len(ev) < EVENT_CHUNK else ev)
            self._n_pending += len(ev)
            if self._n_pending >= EVENT_CHUNK:
                self._flush()
        if chunk.frames is not None and len(chunk.frames):
            fr = chunk.frames
            self._append(self._dataset("frames", "t", fr.t), fr.t)
            self._append(self._dataset("frames", "images", fr.images), fr.images)
            if fr.exposure_us is not None:
                self._append(self._dataset("frames", "exposure_us", fr.exposure_us), fr.exposure_us)
        if chunk.imu is not None and len(chunk.imu):
            im = chunk.imu
            for name, arr in (("t", im.t), ("accel", im.accel), ("gyro", im.gyro)):
                self._append(self._dataset("imu", name, arr), arr)
            if im.temperature is not None:
                temp = np.asarray(im.temperature, np.float32)
                self._append(self._dataset("imu", "temperature", temp), temp)
        if chunk.triggers is not None and len(chunk.triggers):
            tr = chunk.triggers
            self._append(self._dataset("triggers", "t", tr.t), tr.t)
            self._append(self._dataset("triggers", "kind", tr.kind), tr.kind)

    def close(self) -> None:
        h = getattr(self, "_h", None)
        if h is None:
            return
        try:
            self._flush()
            h.attrs["event_count"] = self._count
            if self._t_start is not None:
                h.attrs["t_start"] = self._t_start
                h.attrs["t_end"] = self._t_end
        finally:
            h.close()
            self._h = None
            hdf5_guard.forget(self.path)
