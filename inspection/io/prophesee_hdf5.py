"""Prophesee (Metavision) HDF5 event files: ``CD/events`` and ``EXT_TRIGGER/events``.

Layout written by Metavision SDK / OpenEB (``metavision_file_to_hdf5``):

- root attributes: ``version`` ("1.0"), ``geometry`` ("1280x720"), ``format``,
  ``serial_number``, ``system_ID``, ``generation``, ...
- ``CD/events``: compound ``x <u2, y <u2, p <i2, t <i8`` (16-byte records),
  usually compressed with Prophesee's ECF codec (HDF5 filter id 0x8ECF = 36559);
  ``CD/indexes``: ``id <u8, ts <i8`` seek table (not needed to stream).
- ``EXT_TRIGGER/events``: compound ``p <i2, t <i8, id <i2``.

The ECF codec is not part of hdf5plugin, so such datasets can be read only
when the codec is installed as an HDF5 plugin (``HDF5_PLUGIN_PATH``). When it
is missing the reader raises a :class:`FormatError` that says so and how to
convert the file. Datasets stored uncompressed or with any codec HDF5 knows
(gzip, and the hdf5plugin codecs, which are loaded when available) are read.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import ClassVar, Iterator

import numpy as np

from ..errors import FormatError
from ..events import Events, RecordingChunk, Triggers
from . import hdf5_guard
from .base import MAX_CHUNK_EVENTS, Reader, StreamInfo, register_reader
from .hdf5_guard import CorruptHdf5Error
from .seek_points import row_points

HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"
#: HDF5 filter id of Prophesee's ECF event codec.
ECF_FILTER_ID = 0x8ECF

ECF_HELP = (
    "it is compressed with Prophesee's ECF codec (HDF5 filter 0x8ECF), which is not installed; "
    "install the codec plugin (https://github.com/prophesee-ai/hdf5_ecf, then set HDF5_PLUGIN_PATH "
    "to its folder) or convert the file with OpenEB/Metavision, e.g. `metavision_file_to_dat -i FILE.hdf5` "
    "(or export an uncompressed HDF5), and read that"
)

_CD_FIELDS = ("x", "y", "p", "t")
_TRIGGER_FIELDS = ("p", "t", "id")


def _import_h5py():
    import h5py

    try:  # registers the hdf5plugin codecs (Blosc, LZ4, Zstd, ...) with HDF5
        import hdf5plugin  # noqa: F401
    except ImportError:  # pragma: no cover - hdf5plugin is optional
        pass
    return h5py


def _attr_text(v) -> str:
    if isinstance(v, bytes):
        return v.decode("utf-8", "replace")
    if isinstance(v, np.ndarray) and v.shape == ():
        return _attr_text(v[()])
    return str(v)


def dataset_filters(ds) -> list[tuple[int, str]]:
    """``(filter id, name)`` of every filter in a dataset's pipeline."""
    plist = ds.id.get_create_plist()
    out = []
    for i in range(plist.get_nfilters()):
        fid, _flags, _vals, name = plist.get_filter(i)
        out.append((int(fid), name.decode("ascii", "replace") if isinstance(name, bytes) else str(name)))
    return out


def _has_prophesee_layout(path: Path) -> bool:
    """Whether the HDF5 file holds a ``CD/events`` dataset with x, y, p, t fields.

    Raises
    ------
    CorruptHdf5Error
        libhdf5 crashed or hung on the file's structure (so nothing else may open it in this process).
    """
    try:
        layout = hdf5_guard.inspect(path, partial=True)  # a damaged file of ours is still ours: the reader says why
    except CorruptHdf5Error:
        raise
    except (OSError, FormatError):  # a damaged or foreign file is "not mine"; detection says what it is
        return False
    cd = layout.dataset("CD/events")
    return cd is not None and set(_CD_FIELDS) <= set(cd.dtype.names or ())


@register_reader
class PropheseeHdf5Reader(Reader):
    """Metavision HDF5 event files (``CD/events``, optional ``EXT_TRIGGER/events``).

    Parameters
    ----------
    path : str or os.PathLike
        The ``.hdf5`` file.
    repair : bool
        Drop events that break the event model instead of raising.
    chunk_events : int
        Records read and decoded at a time (the largest chunk; memory stays at that).
    """

    format = "prophesee_hdf5"
    extensions: ClassVar[tuple[str, ...]] = (".hdf5", ".h5")
    description = "Prophesee/Metavision HDF5 (CD/events; ECF codec needs its plugin)"
    has_magic = True

    @classmethod
    def sniff(cls, head: bytes, path: Path) -> bool:
        return head.startswith(HDF5_MAGIC) and _has_prophesee_layout(path)

    def __init__(self, path, *, repair: bool = False, chunk_events: int = MAX_CHUNK_EVENTS):
        super().__init__(path, repair=repair)
        self.chunk_events = max(1, int(chunk_events))
        h5py = _import_h5py()
        # The whole structure first, where a libhdf5 crash on corrupt metadata cannot kill this process.
        self._layout = hdf5_guard.inspect(self.path)
        try:
            self._file = h5py.File(self.path, "r")
        except OSError as e:
            raise self.error(f"not a readable HDF5 file ({e})", offset=0) from None
        try:
            self._open(h5py)
        except BaseException:
            self._file.close()
            raise

    def _open(self, h5py) -> None:
        f = self._file
        cd = f.get("CD/events")
        if cd is None or not isinstance(cd, h5py.Dataset):
            raise self.error("HDF5 file has no 'CD/events' dataset (not a Prophesee event file)")
        names = set(cd.dtype.names or ())
        if not set(_CD_FIELDS) <= names:
            raise self.error(f"'CD/events' has fields {sorted(names)}; expected x, y, p, t")
        if cd.ndim != 1:
            raise self.error(f"'CD/events' has shape {cd.shape}; expected one dimension")
        self._cd = cd
        trig = f.get("EXT_TRIGGER/events")
        self._trig = (
            trig if isinstance(trig, h5py.Dataset) and set(_TRIGGER_FIELDS) <= set(trig.dtype.names or ()) else None
        )
        for ds in (cd, self._trig):
            if ds is not None:
                self._check_codecs(h5py, ds)
                # a flipped dataspace can claim 2**33 records that were never written
                self._layout.require_written(ds.name)
        attrs = {k: _attr_text(v) for k, v in f.attrs.items()}
        width = height = None
        m = re.fullmatch(r"\s*(\d+)\s*x\s*(\d+)\s*", attrs.get("geometry", ""))
        if m:
            width, height = int(m.group(1)), int(m.group(2))
        meta = {
            k2: attrs[k1]
            for k1, k2 in (
                ("serial_number", "serial"),
                ("system_ID", "system_id"),
                ("generation", "sensor_generation"),
                ("format", "format_version"),
                ("version", "file_version"),
                ("date", "date"),
                ("plugin_name", "plugin"),
            )
            if k1 in attrs
        }
        meta["codecs"] = ", ".join(name or str(fid) for fid, name in dataset_filters(cd)) or "none"
        if width is None:
            width, height = self._scan_sensor_size()
            meta["sensor_size_source"] = "scan (no geometry attribute: largest x/y seen + 1)"
        else:
            meta["sensor_size_source"] = "header"
        streams = ["events"] + (["triggers"] if self._trig is not None and len(self._trig) else [])
        self.info = StreamInfo(
            path=str(self.path),
            format=self.format,
            width=width,
            height=height,
            streams=streams,
            metadata=meta,
            event_count=None if self.repair else int(cd.shape[0]),
        )

    def _check_codecs(self, h5py, ds) -> None:
        for fid, _name in dataset_filters(ds):
            if not h5py.h5z.filter_avail(fid):
                if fid == ECF_FILTER_ID:
                    raise self.error(f"cannot read '{ds.name}': {ECF_HELP}")
                raise self.error(
                    f"cannot read '{ds.name}': its codec (HDF5 filter {fid}) is not installed; "
                    "install the matching HDF5 plugin (hdf5plugin covers Blosc, LZ4, Zstd, bitshuffle, ...)"
                )

    def _read(self, ds, i0: int, i1: int) -> np.ndarray:
        try:
            return ds[i0:i1]
        except OSError as e:
            raise self.error(f"cannot decode '{ds.name}' records {i0}-{i1}: {e}") from None

    def _scan_sensor_size(self) -> tuple[int, int]:
        mx = my = -1
        n = self._cd.shape[0]
        step = self.chunk_events
        for i in range(0, n, step):
            rec = self._read(self._cd, i, min(n, i + step))
            if len(rec):
                mx = max(mx, int(rec["x"].max()))
                my = max(my, int(rec["y"].max()))
        return mx + 1, my + 1

    # seeking: a token is a record of CD/events ------------------------------------------
    def resume_at(self, token: int) -> None:
        n = self._cd.shape[0]
        if not 0 <= int(token) < max(n, 1):
            raise self.error(f"seek point at CD/events[{int(token)}] lies outside the {n} records")
        self._start_record = int(token)

    def _chunks(self) -> Iterator[RecordingChunk]:
        cd = self._cd
        n = cd.shape[0]
        step = self.chunk_events
        start = getattr(self, "_start_record", 0)
        # Triggers are few; stream them beside the events, each chunk taking those up to its last event.
        trig_n = self._trig.shape[0] if self._trig is not None else 0
        trig_pos = 0
        if start and trig_n:  # resumed at a seek point: triggers from its time on
            t_start = int(self._read(cd, start, start + 1)["t"][0])
            trig_pos = int(np.searchsorted(self._read(self._trig, 0, trig_n)["t"], t_start, "left"))
        pending = None
        t_before = None
        w, h = self.info.width, self.info.height
        for i in range(start, n, step):
            rec = self._read(cd, i, min(n, i + step))
            ev = Events(rec["t"], rec["x"], rec["y"], np.where(rec["p"] > 0, 1, -1).astype(np.int8), w, h)
            pts_t, pts_k = row_points(ev.t, t_before)
            if len(ev):
                t_before = int(ev.t[-1])
            last = i + step >= n
            triggers = []
            while self._trig is not None and (pending is not None or trig_pos < trig_n):
                if pending is None:
                    pending = self._read(self._trig, trig_pos, min(trig_n, trig_pos + step))
                    trig_pos += len(pending)
                k = len(pending) if last or not len(ev) else int(np.searchsorted(pending["t"], ev.t[-1], side="right"))
                triggers.append(pending[:k])
                pending = pending[k:] if k < len(pending) else None
                if pending is not None:
                    break
            yield RecordingChunk(events=ev, triggers=_triggers(triggers),
                                 extra={"event_index": i, "resume_points": (pts_t, pts_k + i)})
        if n == 0 and trig_n:
            rec = self._read(self._trig, 0, trig_n)
            yield RecordingChunk(events=Events.empty(w, h), triggers=_triggers([rec]))

    def close(self) -> None:
        f = getattr(self, "_file", None)
        if f is not None:
            f.close()
            self._file = None


def _triggers(parts: list[np.ndarray]) -> Triggers | None:
    parts = [p for p in parts if len(p)]
    if not parts:
        return None
    rec = np.concatenate(parts)
    # Same kind code as the RAW readers: 2 * channel id + edge (1 rising, 0 falling).
    kind = rec["id"].astype(np.int16) * 2 + (rec["p"] > 0)
    return Triggers(rec["t"], kind)
