"""The labelled object data-set file: one HDF5 file holding many :class:`ObjectSample` records.

Layout (format version 1)
-------------------------
::

    /                   attrs: evsort_format = "evsort.objects", format_version = 1,
                               roi_size, sensor_size [w, h], class_names (JSON list),
                               generator (JSON object), n_samples, complete
    /events/t           int64   (E,)   absolute µs         } every sample's events, concatenated
    /events/x, /y       uint16  (E,)   relative to the ROI } in sample order; chunked, shuffled,
    /events/p           int8    (E,)   -1 / +1             } gzip or lzf compressed
    /tracks             float64 (R, 5) rows of TRACK_COLUMNS
    /frames/t           int64   (F,)
    /frames/exposure_us int64   (F,)   -1 where unknown
    /frames/images      (F, roi, roi[, c]), dtype of the first frames written (created on demand)
    /sources            variable-length UTF-8 strings, referenced by index
    /index              compound (N,): one row per sample, see INDEX_DTYPE

A sample's events are ``events/*[event_start : event_start + event_count]``, so
reading sample ``i`` costs one index row and one slice per column: O(1) in the
number of samples, and only the chunks holding that slice are decompressed.
gzip, lzf and shuffle are built into every HDF5/h5py: no plugin is needed to read.

The writer streams: samples are buffered up to a bounded number of events and
then appended to the resizable data sets, so memory does not grow with the file.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Sequence

import h5py
import numpy as np

from evsort.inspection.errors import ConfigError, FormatError
from evsort.inspection.events import P_DTYPE, T_DTYPE, XY_DTYPE, Events, Frames
from evsort.inspection.io import hdf5_guard
from evsort.inspection.objects import TRACK_COLUMNS, ObjectSample

FORMAT_NAME = "evsort.objects"
FORMAT_VERSION = 1

#: One row of ``/index``. ``frame_count`` is -1 when the sample has no frames at all
#: (``frames=None``), as opposed to an empty :class:`Frames`; ``label`` indexes
#: ``class_names`` and ``source`` indexes ``/sources`` (-1: none).
INDEX_DTYPE = np.dtype(
    [
        ("event_start", "<i8"),
        ("event_count", "<i8"),
        ("track_start", "<i8"),
        ("track_count", "<i8"),
        ("frame_start", "<i8"),
        ("frame_count", "<i8"),
        ("frames_have_exposure", "u1"),
        ("object_id", "<i8"),
        ("t_start_us", "<i8"),
        ("t_end_us", "<i8"),
        ("has_fully_visible", "u1"),
        ("fully_visible_start_us", "<i8"),
        ("fully_visible_end_us", "<i8"),
        ("has_window", "u1"),
        ("window_start_us", "<i8"),
        ("window_end_us", "<i8"),
        ("label", "<i4"),
        ("source", "<i4"),
        ("sensor_width", "<i4"),
        ("sensor_height", "<i4"),
    ]
)

_EVENT_COLUMNS = (("t", T_DTYPE), ("x", XY_DTYPE), ("y", XY_DTYPE), ("p", P_DTYPE))
#: Elements per chunk of the event columns: 16 Ki events = 128 KiB of t; a sample of a few
#: thousand events decompresses one or two chunks per column on random access.
EVENT_CHUNK = 1 << 14
_TRACK_CHUNK = 4096
_INDEX_CHUNK = 1024
_COMPRESSIONS = ("gzip", "lzf", "none")


def _json_attr(value) -> str:
    return json.dumps(value, sort_keys=True, default=_json_default)


def _json_default(o):
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (Path, os.PathLike)):
        return os.fspath(o)
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


def _filters(compression: str, level: int | None) -> dict:
    if compression not in _COMPRESSIONS:
        raise ConfigError(f"unknown compression {compression!r}; use one of {', '.join(_COMPRESSIONS)}")
    if compression == "none":
        return {}
    if compression == "gzip":
        return {"compression": "gzip", "compression_opts": 4 if level is None else int(level), "shuffle": True}
    return {"compression": "lzf", "shuffle": True}


# --------------------------------------------------------------------------------------------
# writer


class ObjectDatasetWriter:
    """Append :class:`ObjectSample` records to a data-set file in bounded memory.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.h5`` file.
    roi_size : int
        Side of every sample's square ROI; a sample with another size is refused.
    sensor_size : (int, int)
        The camera the samples come from (file metadata; each sample also keeps its own).
    class_names : sequence of str, optional
        The classes, in the order that defines label indices. When given, a
        sample whose label is not among them is refused; when omitted, classes
        are added in order of first appearance.
    generator : dict, optional
        How the data set was made (JSON-serialisable); stored as metadata.
    mode : {"w", "a"}
        ``"w"`` creates (or overwrites) the file; ``"a"`` appends to an existing
        data set, which must have the same ROI size.
    compression : {"gzip", "lzf", "none"}
        Filter of the chunked data sets; ``compression_level`` is gzip's level (default 4).
    flush_events : int
        Buffered events that trigger a write to disk; bounds the writer's memory.

    Notes
    -----
    :meth:`append` is the single entry point: the data-set builder, the tracker's
    ``evsort dataset extract`` and the splitter all write through it. The writer
    is a context manager; leaving the block, also through an exception, closes
    the file readable with everything appended so far.
    """

    def __init__(
        self,
        path,
        roi_size: int,
        sensor_size: tuple[int, int],
        *,
        class_names: Sequence[str] | None = None,
        generator: dict | None = None,
        mode: str = "w",
        compression: str = "gzip",
        compression_level: int | None = None,
        flush_events: int = 1 << 20,
    ):
        self.path = Path(path)
        if mode not in ("w", "a"):
            raise ConfigError(f"writer mode must be 'w' or 'a', not {mode!r}")
        if self.path.is_dir():
            raise FormatError(self.path, "is a directory; give an output file name")
        if not self.path.parent.exists():
            raise FormatError(self.path, f"output folder {self.path.parent} does not exist")
        self.roi_size = int(roi_size)
        if self.roi_size <= 0 or self.roi_size > np.iinfo(XY_DTYPE).max:
            raise ConfigError(f"ROI size must be a positive pixel count, not {roi_size}")
        self.sensor_size = (int(sensor_size[0]), int(sensor_size[1]))
        self._fixed_classes = class_names is not None
        self.class_names: list[str] = [str(c) for c in (class_names or ())]
        if len(set(self.class_names)) != len(self.class_names):
            raise ConfigError(f"class names repeat: {self.class_names}")
        self.generator = dict(generator or {})
        self.flush_events = max(1, int(flush_events))
        self._filters = _filters(compression, compression_level)
        self._sources: list[str] = []
        self._source_ids: dict[str, int] = {}
        self._closed = False
        self._pending_rows: list[np.ndarray] = []
        self._pending_events: list[Events] = []
        self._pending_tracks: list[np.ndarray] = []
        self._pending_frames: list[Frames] = []
        self._pending_n_events = 0
        self._pending_frame_bytes = 0
        if mode == "a" and self.path.exists():
            self._open_existing()
        else:
            self._create()

    # file set-up ---------------------------------------------------------------------------
    def _create(self) -> None:
        try:
            f = h5py.File(self.path, "w", track_order=True)
        except OSError as e:
            raise FormatError(self.path, f"cannot create: {e}") from None
        self._f = f
        f.attrs["evsort_format"] = FORMAT_NAME
        f.attrs["format_version"] = FORMAT_VERSION
        f.attrs["roi_size"] = self.roi_size
        f.attrs["sensor_size"] = np.asarray(self.sensor_size, dtype=np.int64)
        f.attrs["complete"] = False
        ev = f.create_group("events")
        for name, dtype in _EVENT_COLUMNS:
            ev.create_dataset(name, shape=(0,), maxshape=(None,), dtype=dtype, chunks=(EVENT_CHUNK,), **self._filters)
        f.create_dataset(
            "tracks",
            shape=(0, len(TRACK_COLUMNS)),
            maxshape=(None, len(TRACK_COLUMNS)),
            dtype=np.float64,
            chunks=(_TRACK_CHUNK, len(TRACK_COLUMNS)),
            **self._filters,
        )
        fr = f.create_group("frames")
        fr.create_dataset("t", shape=(0,), maxshape=(None,), dtype=T_DTYPE, chunks=(_TRACK_CHUNK,), **self._filters)
        fr.create_dataset(
            "exposure_us", shape=(0,), maxshape=(None,), dtype=T_DTYPE, chunks=(_TRACK_CHUNK,), **self._filters
        )
        f.create_dataset("sources", shape=(0,), maxshape=(None,), dtype=h5py.string_dtype("utf-8"), chunks=(256,))
        f.create_dataset(
            "index", shape=(0,), maxshape=(None,), dtype=INDEX_DTYPE, chunks=(_INDEX_CHUNK,), **self._filters
        )
        self._write_metadata()

    def _open_existing(self) -> None:
        meta = _check_file(self.path)  # raises FormatError on foreign files
        if meta["roi_size"] != self.roi_size:
            raise ConfigError(
                f"{self.path}: has ROI {meta['roi_size']}, cannot append samples with ROI {self.roi_size}"
            )
        try:
            self._f = h5py.File(self.path, "r+")
        except OSError as e:
            raise FormatError(self.path, f"cannot open for appending: {e}") from None
        f = self._f
        old = meta["class_names"]
        if self._fixed_classes and self.class_names[: len(old)] != old:
            raise ConfigError(f"{self.path}: holds classes {old}, not compatible with {self.class_names}")
        if len(self.class_names) < len(old):
            self.class_names = list(old)
        if not self.generator:
            self.generator = meta["generator"]
        self._sources = [s.decode() if isinstance(s, bytes) else str(s) for s in f["sources"][()]]
        self._source_ids = {s: i for i, s in enumerate(self._sources)}
        f.attrs["complete"] = False

    def _write_metadata(self) -> None:
        f = self._f
        f.attrs["class_names"] = _json_attr(self.class_names)
        f.attrs["generator"] = _json_attr(self.generator)
        f.attrs["n_samples"] = int(f["index"].shape[0])

    # appending -----------------------------------------------------------------------------
    def __len__(self) -> int:
        """Samples written so far, buffered ones included."""
        return int(self._f["index"].shape[0]) + len(self._pending_rows)

    def append(self, sample: ObjectSample) -> int:
        """Add one sample; return its index in the file.

        Raises
        ------
        ConfigError
            The sample does not fit the file (other ROI size, events outside
            the ROI or out of time order, unknown class with fixed classes).
        """
        if self._closed:
            raise ConfigError(f"{self.path}: writer is closed")
        ev = sample.events
        where = f"{self.path}: sample {len(self)} (object {sample.object_id})"
        if int(sample.roi_size) != self.roi_size:
            raise ConfigError(f"{where}: ROI {sample.roi_size}, the file holds ROI {self.roi_size}")
        if len(ev):
            prob = ev.with_sensor(self.roi_size, self.roi_size).first_problem()
            if prob is not None:
                raise ConfigError(f"{where}: event {prob[1]}: {prob[0]} (ROI {self.roi_size}x{self.roi_size})")
        track = np.ascontiguousarray(sample.track, dtype=np.float64).reshape(-1, len(TRACK_COLUMNS))
        row = np.zeros((), dtype=INDEX_DTYPE)
        row["event_count"] = len(ev)
        row["track_count"] = track.shape[0]
        row["object_id"] = int(sample.object_id)
        row["t_start_us"] = int(sample.t_start_us)
        row["t_end_us"] = int(sample.t_end_us)
        if sample.fully_visible_us is not None:
            row["has_fully_visible"] = 1
            row["fully_visible_start_us"], row["fully_visible_end_us"] = (int(v) for v in sample.fully_visible_us)
        if sample.window_us is not None:
            row["has_window"] = 1
            row["window_start_us"], row["window_end_us"] = (int(v) for v in sample.window_us)
        row["label"] = self._label_index(sample.label, where)
        row["source"] = self._source_index(sample.source)
        row["sensor_width"], row["sensor_height"] = (int(v) for v in sample.sensor_size)
        frames = sample.frames
        if frames is None:
            row["frame_count"] = -1
        else:
            self._check_frames(frames, where)
            row["frame_count"] = len(frames)
            row["frames_have_exposure"] = frames.exposure_us is not None
            if len(frames):
                self._pending_frames.append(frames)
                self._pending_frame_bytes += frames.images.nbytes
        self._pending_rows.append(row)
        self._pending_events.append(ev)
        self._pending_tracks.append(track)
        self._pending_n_events += len(ev)
        index = len(self) - 1
        if (
            self._pending_n_events >= self.flush_events
            or self._pending_frame_bytes >= 8 * self.flush_events
            or len(self._pending_rows) >= 8192
        ):
            self.flush()
        return index

    def _label_index(self, label, where: str) -> int:
        if label is None:
            return -1
        label = str(label)
        try:
            return self.class_names.index(label)
        except ValueError:
            if self._fixed_classes:
                raise ConfigError(f"{where}: label {label!r} is not one of the classes {self.class_names}") from None
            self.class_names.append(label)
            return len(self.class_names) - 1

    def _source_index(self, source) -> int:
        if source is None:
            return -1
        source = str(source)
        i = self._source_ids.get(source)
        if i is None:
            i = self._source_ids[source] = len(self._sources)
            self._sources.append(source)
        return i

    def _check_frames(self, frames: Frames, where: str) -> None:
        if not len(frames):
            return
        shape = frames.images.shape[1:]
        if shape[:2] != (self.roi_size, self.roi_size):
            raise ConfigError(
                f"{where}: frames are {shape[1]}x{shape[0]}, not cropped to the ROI {self.roi_size}x{self.roi_size}"
            )
        f = self._f
        if "images" in f["frames"]:
            ds = f["frames/images"]
            if ds.shape[1:] != shape or ds.dtype != frames.images.dtype:
                raise ConfigError(
                    f"{where}: frames {frames.images.dtype}{list(shape)} differ from the file's "
                    f"{ds.dtype}{list(ds.shape[1:])}"
                )
        elif self._pending_frames:
            first = self._pending_frames[0].images
            if first.shape[1:] != shape or first.dtype != frames.images.dtype:
                raise ConfigError(
                    f"{where}: frames {frames.images.dtype}{list(shape)} differ from earlier ones "
                    f"{first.dtype}{list(first.shape[1:])}"
                )

    def flush(self) -> None:
        """Write the buffered samples to the file."""
        if not self._pending_rows:
            return
        f = self._f
        rows = np.stack(self._pending_rows)
        ev_base = f["events/t"].shape[0]
        tr_base = f["tracks"].shape[0]
        fr_base = f["frames/t"].shape[0]
        ev_n = rows["event_count"].astype(np.int64)
        tr_n = rows["track_count"].astype(np.int64)
        fr_n = np.maximum(rows["frame_count"], 0).astype(np.int64)
        rows["event_start"] = ev_base + np.concatenate(([0], np.cumsum(ev_n)[:-1]))
        rows["track_start"] = tr_base + np.concatenate(([0], np.cumsum(tr_n)[:-1]))
        rows["frame_start"] = fr_base + np.concatenate(([0], np.cumsum(fr_n)[:-1]))
        if self._pending_n_events:
            for name, _ in _EVENT_COLUMNS:
                _append(f[f"events/{name}"], np.concatenate([getattr(e, name) for e in self._pending_events]))
        if tr_n.sum():
            _append(f["tracks"], np.concatenate(self._pending_tracks))
        if self._pending_frames:
            images = np.concatenate([fr.images for fr in self._pending_frames])
            if "images" not in f["frames"]:
                shape = images.shape[1:]
                f["frames"].create_dataset(
                    "images",
                    shape=(0, *shape),
                    maxshape=(None, *shape),
                    dtype=images.dtype,
                    chunks=(1, *shape),
                    **self._filters,
                )
            _append(f["frames/images"], images)
            _append(f["frames/t"], np.concatenate([fr.t for fr in self._pending_frames]))
            exp = [
                fr.exposure_us if fr.exposure_us is not None else np.full(len(fr), -1, T_DTYPE)
                for fr in self._pending_frames
            ]
            _append(f["frames/exposure_us"], np.concatenate(exp))
        n_src = f["sources"].shape[0]
        if len(self._sources) > n_src:
            _append(f["sources"], np.array(self._sources[n_src:], dtype=object))
        _append(f["index"], rows)
        self._pending_rows.clear()
        self._pending_events.clear()
        self._pending_tracks.clear()
        self._pending_frames.clear()
        self._pending_n_events = 0
        self._pending_frame_bytes = 0
        self._write_metadata()

    def close(self) -> None:
        """Flush, mark the file complete and close it; safe to call twice."""
        if self._closed:
            return
        try:
            self.flush()
            self._f.attrs["complete"] = True
        finally:
            self._closed = True
            self._f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def _append(ds: h5py.Dataset, data: np.ndarray) -> None:
    n = ds.shape[0]
    ds.resize(n + data.shape[0], axis=0)
    ds[n:] = data


# --------------------------------------------------------------------------------------------
# reader


def _read_attrs(path: Path, f: h5py.File) -> dict:
    fmt = f.attrs.get("evsort_format")
    if isinstance(fmt, bytes):
        fmt = fmt.decode()
    if fmt != FORMAT_NAME:
        raise FormatError(path, "an HDF5 file, but not an evsort object data set (no evsort_format attribute)")
    version = int(f.attrs.get("format_version", -1))
    if version < 1 or version > FORMAT_VERSION:
        raise FormatError(
            path, f"object data-set format version {version}; this evsort reads versions 1 to {FORMAT_VERSION}"
        )
    missing = [
        k
        for k in (
            "events/t",
            "events/x",
            "events/y",
            "events/p",
            "tracks",
            "frames/t",
            "frames/exposure_us",
            "sources",
            "index",
        )
        if k not in f
    ]
    if missing:
        raise FormatError(path, f"object data set lacks {', '.join(missing)}")
    try:
        class_names = json.loads(f.attrs["class_names"])
        generator = json.loads(f.attrs["generator"])
        roi = int(f.attrs["roi_size"])
        sensor = tuple(int(v) for v in f.attrs["sensor_size"])
    except (KeyError, ValueError, TypeError) as e:
        raise FormatError(path, f"object data set has broken metadata: {e}") from None
    if f["index"].dtype != INDEX_DTYPE:
        raise FormatError(path, "object data set index has an unexpected layout")
    return {
        "format_version": version,
        "roi_size": roi,
        "sensor_size": sensor,
        "class_names": [str(c) for c in class_names],
        "generator": generator,
        "complete": bool(f.attrs.get("complete", False)),
    }


def _check_file(path: Path) -> dict:
    path = Path(path)
    if not path.exists():
        raise FormatError(path, "no such file")
    if path.is_dir():
        raise FormatError(path, "is a directory, not an object data set")
    if not h5py.is_hdf5(path):
        raise FormatError(path, "not an HDF5 file (an object data set is HDF5)", offset=0)
    # the structure is walked where a corrupt file cannot crash this process (hdf5_guard)
    hdf5_guard.inspect(path)
    try:
        with h5py.File(path, "r") as f:
            return _read_attrs(path, f)
    except OSError as e:
        raise FormatError(path, f"cannot read HDF5: {e}") from None


class _Handle:
    """The open file, shared by a data set and its subsets; reopened after a fork."""

    #: Chunk cache per data set: holds several event chunks, so neighbouring samples
    #: decompress a chunk once.
    CACHE_BYTES = 8 << 20

    def __init__(self, path: Path):
        self.path = path
        self.pid = -1
        self.f: h5py.File | None = None
        self._datasets: dict[str, h5py.Dataset] = {}

    def get(self) -> h5py.File:
        if self.f is None or self.pid != os.getpid():
            try:
                self.f = h5py.File(self.path, "r", rdcc_nbytes=self.CACHE_BYTES)
            except OSError as e:
                raise FormatError(self.path, f"cannot read HDF5: {e}") from None
            self.pid = os.getpid()
            self._datasets = {}
        return self.f

    def dataset(self, name: str) -> h5py.Dataset:
        """An open data set, kept open: a data set's chunk cache lives as long as its handle."""
        f = self.get()
        ds = self._datasets.get(name)
        if ds is None:
            ds = self._datasets[name] = f[name]
        return ds

    def close(self) -> None:
        if self.f is not None and self.pid == os.getpid():
            self.f.close()
        self.f = None
        self._datasets = {}


@dataclass
class EventBatch:
    """Several samples' events as flat numpy columns: sample ``k`` is ``[offsets[k], offsets[k + 1])``."""

    indices: np.ndarray
    labels: np.ndarray
    offsets: np.ndarray
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    p: np.ndarray

    def __len__(self) -> int:
        return self.indices.shape[0]


class ObjectDataset:
    """Read an object data-set file: random access by index, batches, subsets.

    Parameters
    ----------
    path : str or os.PathLike
        A file written by :class:`ObjectDatasetWriter`.

    Raises
    ------
    FormatError
        The file is missing, not HDF5, not an object data set, of a newer
        format version, or inconsistent.

    Notes
    -----
    The index (one small row per sample) is loaded at opening; events, tracks
    and frames are read per sample on demand. The object pickles as its path
    and selection, and reopens the file lazily in each process, so it can be
    handed to worker processes (e.g. a torch ``DataLoader`` with workers).
    """

    metadata: dict
    _handle: "_Handle"
    _index_all: np.ndarray
    _sources: list[str]

    def __init__(self, path, *, _rows: np.ndarray | None = None, _parent: "ObjectDataset | None" = None):
        self.path = Path(path)
        if _parent is not None:
            self._handle = _parent._handle
            self.metadata = _parent.metadata
            self._index_all = _parent._index_all
            self._sources = _parent._sources
            self._rows = _rows
            return
        self.metadata = _check_file(self.path)
        self._handle = _Handle(self.path)
        f = self._handle.get()
        try:
            self._index_all = f["index"][()]
            self._sources = [s.decode() if isinstance(s, bytes) else str(s) for s in f["sources"][()]]
            lengths = {k: f[k].shape[0] for k in ("events/t", "events/x", "events/y", "events/p")}
            n_tracks = f["tracks"].shape[0]
            n_frames = f["frames/t"].shape[0]
            n_images = f["frames/images"].shape[0] if "images" in f["frames"] else 0
        except OSError as e:
            raise FormatError(self.path, f"cannot read the index: {e}") from None
        if len(set(lengths.values())) != 1:
            raise FormatError(self.path, f"event columns differ in length: {lengths}")
        idx = self._index_all
        if len(idx):
            problems = (
                ("events", idx["event_start"] + idx["event_count"], lengths["events/t"]),
                ("tracks", idx["track_start"] + idx["track_count"], n_tracks),
                (
                    "frames",
                    idx["frame_start"] + np.maximum(idx["frame_count"], 0),
                    min(n_frames, n_images) if n_images else 0,
                ),
            )
            for what, ends, total in problems:
                bad = np.flatnonzero(ends > total)
                if bad.size:
                    raise FormatError(
                        self.path,
                        f"index row {int(bad[0])} points past the end of {what} ({int(ends[bad[0]])} > {total}); the "
                        "file is truncated",
                    )
            bad = np.flatnonzero((idx["label"] >= len(self.metadata["class_names"])) | (idx["label"] < -1))
            if bad.size:
                raise FormatError(
                    self.path, f"index row {int(bad[0])} has label {int(idx['label'][bad[0]])} outside the class list"
                )
        self._rows = np.arange(len(idx), dtype=np.int64)

    # metadata ------------------------------------------------------------------------------
    @property
    def roi_size(self) -> int:
        return self.metadata["roi_size"]

    @property
    def sensor_size(self) -> tuple[int, int]:
        return self.metadata["sensor_size"]

    @property
    def class_names(self) -> list[str]:
        return list(self.metadata["class_names"])

    @property
    def generator(self) -> dict:
        return dict(self.metadata["generator"])

    @property
    def index(self) -> np.ndarray:
        """The index rows of the selected samples (structured numpy array, INDEX_DTYPE)."""
        return self._index_all[self._rows]

    @property
    def labels(self) -> np.ndarray:
        """Class index of every selected sample (int64; -1 where unlabelled)."""
        return self._index_all["label"][self._rows].astype(np.int64)

    @property
    def event_counts(self) -> np.ndarray:
        return self._index_all["event_count"][self._rows].astype(np.int64)

    @property
    def file_rows(self) -> np.ndarray:
        """Position in the file of each selected sample."""
        return self._rows.copy()

    def class_counts(self) -> dict[str, int]:
        """Samples per class name (``None`` for unlabelled ones), classes in file order."""
        counts = np.bincount(self.labels + 1, minlength=len(self.class_names) + 1)
        out = {name: int(counts[i + 1]) for i, name in enumerate(self.class_names)}
        if counts[0]:
            out[None] = int(counts[0])
        return out

    def __len__(self) -> int:
        return self._rows.shape[0]

    def __repr__(self) -> str:
        return (
            f"ObjectDataset({os.fspath(self.path)!r}, n={len(self)}, roi={self.roi_size}, classes={self.class_names})"
        )

    # access --------------------------------------------------------------------------------
    def _row(self, i) -> int:
        n = len(self)
        i = int(i)
        if i < -n or i >= n:
            raise IndexError(f"sample {i} out of range: {self.path} holds {n} samples")
        return int(self._rows[i % n])

    def __getitem__(self, i) -> ObjectSample:
        if isinstance(i, slice):
            raise TypeError("index an ObjectDataset with an integer; use subset() for a selection")
        return self._read_sample(self._row(i))

    #: Events read at once when iterating over the samples (bounds the memory of ``for s in ds``).
    ITER_EVENTS = 1 << 20

    def __iter__(self) -> Iterator[ObjectSample]:
        counts = self.event_counts
        start = 0
        n = len(self)
        while start < n:
            # as many following samples as fit in ITER_EVENTS (at least one)
            stop = (
                start
                + 1
                + int(
                    np.searchsorted(
                        np.cumsum(counts[start + 1 : start + 4097]), self.ITER_EVENTS - counts[start], side="right"
                    )
                )
            )
            rows = self._rows[start:stop]
            for r, e in zip(rows, self._events_for_rows(rows)):
                yield self._read_sample(int(r), e)
            start = stop

    def event_arrays(self, i) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Sample ``i``'s event columns ``(t, x, y, p)`` as plain numpy arrays."""
        r = self._index_all[self._row(i)]
        return self._read_events(int(r["event_start"]), int(r["event_count"]))

    def _read_events(self, start: int, count: int):
        h = self._handle
        try:
            return tuple(h.dataset(f"events/{name}")[start : start + count] for name, _ in _EVENT_COLUMNS)
        except OSError as e:
            raise FormatError(self.path, f"cannot read events {start}..{start + count}: {e}") from None

    def _read_sample(self, row: int, events: tuple | None = None) -> ObjectSample:
        r = self._index_all[row]
        h = self._handle
        if events is None:
            events = self._read_events(int(r["event_start"]), int(r["event_count"]))
        roi = self.roi_size
        try:
            ts, tn = int(r["track_start"]), int(r["track_count"])
            track = h.dataset("tracks")[ts : ts + tn] if tn else np.empty((0, len(TRACK_COLUMNS)))
            frames = None
            fc = int(r["frame_count"])
            if fc >= 0:
                fs = int(r["frame_start"])
                if fc:
                    images = h.dataset("frames/images")[fs : fs + fc]
                    ft = h.dataset("frames/t")[fs : fs + fc]
                    exp = h.dataset("frames/exposure_us")[fs : fs + fc] if r["frames_have_exposure"] else None
                else:
                    dt = h.dataset("frames/images").dtype if "images" in h.get()["frames"] else np.uint8
                    images, ft, exp = np.empty((0, roi, roi), dt), np.empty(0, T_DTYPE), None
                    if r["frames_have_exposure"]:
                        exp = np.empty(0, T_DTYPE)
                frames = Frames(ft, images, exp)
        except OSError as e:
            raise FormatError(self.path, f"cannot read sample at row {row}: {e}") from None
        label = int(r["label"])
        source = int(r["source"])
        return ObjectSample(
            object_id=int(r["object_id"]),
            roi_size=roi,
            events=Events(*events, roi, roi),
            t_start_us=int(r["t_start_us"]),
            t_end_us=int(r["t_end_us"]),
            track=track,
            fully_visible_us=(int(r["fully_visible_start_us"]), int(r["fully_visible_end_us"]))
            if r["has_fully_visible"]
            else None,
            frames=frames,
            label=self.metadata["class_names"][label] if label >= 0 else None,
            source=self._sources[source] if source >= 0 else None,
            sensor_size=(int(r["sensor_width"]), int(r["sensor_height"])),
            window_us=(int(r["window_start_us"]), int(r["window_end_us"])) if r["has_window"] else None,
        )

    def _batch_rows(self, batch_size: int, shuffle: bool, seed, drop_last: bool) -> Iterator[np.ndarray]:
        if batch_size < 1:
            raise ConfigError(f"batch size must be at least 1, not {batch_size}")
        order = np.arange(len(self))
        if shuffle:
            order = np.random.default_rng(seed).permutation(len(self))
        for s in range(0, len(order), batch_size):
            sel = order[s : s + batch_size]
            if drop_last and sel.shape[0] < batch_size:
                return
            yield sel

    def _events_for_rows(self, rows: np.ndarray) -> list[tuple]:
        """Event columns of several file rows; one read per column when the rows lie back to back."""
        idx = self._index_all[rows]
        starts = idx["event_start"].astype(np.int64)
        counts = idx["event_count"].astype(np.int64)
        if len(rows) > 1 and np.all(starts[1:] == starts[:-1] + counts[:-1]):
            cols = self._read_events(int(starts[0]), int(counts.sum()))
            cuts = np.cumsum(counts)[:-1]
            return list(zip(*(np.split(c, cuts) for c in cols)))
        return [self._read_events(int(s), int(c)) for s, c in zip(starts, counts)]

    def iter_batches(
        self,
        batch_size: int,
        *,
        shuffle: bool = False,
        seed: int | None = None,
        drop_last: bool = False,
        as_arrays: bool = False,
    ) -> Iterator[list[ObjectSample] | EventBatch]:
        """Yield the samples in batches.

        Parameters
        ----------
        batch_size : int
            Samples per batch (the last one may be shorter unless ``drop_last``).
        shuffle, seed : bool, int
            Visit the samples in a random order drawn from ``seed``.
        as_arrays : bool
            Yield :class:`EventBatch` (flat numpy columns plus offsets and labels)
            instead of lists of :class:`ObjectSample`.
        """
        for sel in self._batch_rows(batch_size, shuffle, seed, drop_last):
            rows = self._rows[sel]
            evs = self._events_for_rows(rows)
            if as_arrays:
                counts = np.array([len(e[0]) for e in evs], dtype=np.int64)
                offsets = np.concatenate(([0], np.cumsum(counts)))
                cols = [
                    np.concatenate([e[k] for e in evs]) if evs else np.empty(0, d)
                    for k, (_, d) in enumerate(_EVENT_COLUMNS)
                ]
                yield EventBatch(sel.astype(np.int64), self._index_all["label"][rows].astype(np.int64), offsets, *cols)
            else:
                yield [self._read_sample(int(r), e) for r, e in zip(rows, evs)]

    def subset(self, indices) -> "ObjectDataset":
        """A view on some samples (indices into this data set, in the given order), sharing the open file."""
        indices = np.asarray(indices)
        if indices.dtype == np.bool_:
            if indices.shape != (len(self),):
                raise IndexError(f"boolean selection of length {indices.shape[0]} for {len(self)} samples")
            indices = np.flatnonzero(indices)
        indices = indices.astype(np.int64).reshape(-1)
        n = len(self)
        bad = np.flatnonzero((indices < -n) | (indices >= n))
        if bad.size:
            raise IndexError(f"sample {int(indices[bad[0]])} out of range: {self.path} holds {n} samples")
        return ObjectDataset(self.path, _rows=self._rows[indices % n] if n else indices, _parent=self)

    # lifetime ------------------------------------------------------------------------------
    def close(self) -> None:
        """Close the file (for this data set and every subset sharing it; they reopen on next access)."""
        self._handle.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def __getstate__(self):
        return {
            "path": self.path,
            "metadata": self.metadata,
            "index": self._index_all,
            "sources": self._sources,
            "rows": self._rows,
        }

    def __setstate__(self, state):
        self.path = state["path"]
        self.metadata = state["metadata"]
        self._index_all = state["index"]
        self._sources = state["sources"]
        self._rows = state["rows"]
        self._handle = _Handle(self.path)


def is_object_dataset(path) -> bool:
    """Whether ``path`` is an HDF5 file written by :class:`ObjectDatasetWriter` (cheap: reads one attribute)."""
    try:
        if not h5py.is_hdf5(path):
            return False
        layout = hdf5_guard.inspect(path, partial=True)
    except (OSError, FormatError):
        return False
    return layout.root_attr_text("evsort_format") == FORMAT_NAME


def open_object_dataset(path) -> ObjectDataset:
    """Open a data-set file for reading (same as ``ObjectDataset(path)``)."""
    return ObjectDataset(path)
