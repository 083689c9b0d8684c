"""Walking an HDF5 file's structure without letting a corrupt file crash the process.

libhdf5 trusts the metadata of files whose superblock is version 0 or 1 (no
checksums): a flipped bit in a B-tree node, a local or global heap or an object
header can make it read through a wild pointer and die with SIGSEGV, or loop
forever, taking the user's ``evsort`` process with it. Python cannot catch
that. Files with superblock version 2 or 3 (HDF5 ≥ 1.8 formats; evsort writes
the 1.10 one) carry a checksum on every metadata block, which libhdf5 verifies
on read, so damage there surfaces as an ordinary error — except in the global
heap (variable-length strings and references), which has none.

:func:`inspect` therefore does the first full metadata walk — open, every
object, every attribute value, every dataset's type, shape, filters and its
whole chunk index — in a forked child process when the file has no checksums
or has attribute values in the global heap, and in this process otherwise. A
child that dies from a signal or does not finish in time (:data:`WALK_TIMEOUT_S`
plus one second per :data:`WALK_BYTES_PER_S` of file) becomes a
:class:`CorruptHdf5Error`. After a clean walk the readers touch only metadata
the child already read (libhdf5 is deterministic on identical bytes); damage to
chunk payloads surfaces as a filter error (deflate stream, Fletcher-32) or as
values the event validation rejects.

The result, a :class:`Hdf5Layout`, is cached per file identity (path, inode,
size, mtime), so format detection and the reader share one walk.
"""

from __future__ import annotations

import base64
import gc
import json
import os
import select
import signal
import sys
import threading
import time
import warnings
from collections import OrderedDict
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..errors import FormatError

HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
#: Seconds a child's structure walk may take before the file counts as one that hangs libhdf5 ...
WALK_TIMEOUT_S = 15.0
#: ... plus one second per this many bytes of file: a long recording's chunk index takes a while (~4 µs a chunk).
WALK_BYTES_PER_S = 20 << 20
#: Objects (groups and datasets) walked at most; event files hold a dozen.
MAX_OBJECTS = 10_000
#: Largest attribute value read (bytes); a corrupt dataspace can claim terabytes.
MAX_ATTRIBUTE_BYTES = 16 << 20
_CACHE_SIZE = 64
_lock = threading.Lock()


class CorruptHdf5Error(FormatError):
    """libhdf5 crashed or hung walking the file: nothing may open it in this process."""


@dataclass(frozen=True)
class DatasetLayout:
    """What the walk learned about one dataset."""

    shape: tuple[int, ...]
    dtype: np.dtype
    chunks: tuple[int, ...] | None
    #: ``(filter id, name)`` of each filter in the pipeline.
    filters: tuple[tuple[int, str], ...]
    #: Chunks allocated in the file (chunked layout), else 0.
    stored_chunks: int
    #: Bytes allocated in the file for a contiguous or compact dataset, else 0.
    stored_bytes: int

    def rows_stored(self) -> int:
        """Most rows (first-axis entries) the allocated storage can hold.

        A corrupt dataspace can claim billions of rows that were never written
        (HDF5 would hand out fill values for them); a recording's datasets are
        written in full, so their shape must not exceed this.
        """
        if not self.shape:
            return 0
        if self.chunks is not None:
            return self.stored_chunks * self.chunks[0]
        row = int(np.prod(self.shape[1:], dtype=np.int64)) * self.dtype.itemsize
        return self.stored_bytes // max(1, row)


@dataclass(frozen=True)
class Hdf5Layout:
    """An HDF5 file's structure: groups, datasets and every object's attributes.

    When the walk stopped at an HDF5 error, :attr:`error` says where and why and the
    other fields hold what was read before it.
    """

    path: str
    #: Superblock version: 0/1 without metadata checksums, 2/3 with.
    superblock: int
    groups: frozenset[str]
    datasets: dict[str, DatasetLayout]
    #: Object path ("/", "/events", ...) → attribute name → value (numbers, str, bytes, lists).
    attrs: dict[str, dict[str, object]]
    #: Whether the walk ran in a child process (no metadata checksums).
    walked_in_child: bool = False
    #: Whether :data:`MAX_OBJECTS` stopped the walk early.
    truncated: bool = False
    #: Why the walk stopped early ("corrupt HDF5 file (/events/t): ..."), or None.
    error: str | None = None
    #: Byte offset of the damage, where known.
    error_offset: int | None = None

    def root_attr_text(self, name: str) -> str | None:
        """A root attribute as text (bytes decoded), or ``None`` when absent."""
        v = self.attrs.get("/", {}).get(name)
        if isinstance(v, bytes):
            return v.decode("utf-8", "replace")
        return None if v is None else str(v)

    def has_dataset(self, name: str) -> bool:
        return "/" + name.strip("/") in self.datasets

    def dataset(self, name: str) -> DatasetLayout | None:
        return self.datasets.get("/" + name.strip("/"))

    def require_written(self, name: str) -> None:
        """Raise :class:`FormatError` when dataset ``name`` claims more rows than its storage holds."""
        ds = self.dataset(name)
        if ds is not None and ds.shape and ds.shape[0] > ds.rows_stored():
            raise FormatError(
                self.path,
                f"/{name.strip('/')} claims {ds.shape[0]} rows but its stored data holds at most "
                f"{ds.rows_stored()} (corrupt dataspace or unwritten data)",
            )


def superblock_version(path) -> int | None:
    """Version of the file's superblock, or ``None`` without an HDF5 signature.

    The signature sits at byte 0 or, after a user block, at 512, 1024, 2048, ...
    """
    size = os.path.getsize(path)
    with open(path, "rb") as f:
        pos = 0
        while pos + 9 <= size:
            f.seek(pos)
            head = f.read(9)
            if head[:8] == HDF5_SIGNATURE:
                return head[8]
            pos = 512 if pos == 0 else pos * 2
    return None


def _plain(value):
    """An attribute value as plain Python data (numbers, str, bytes, lists)."""
    if isinstance(value, np.ndarray):
        if value.shape == ():
            return _plain(value[()])
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


class _Damage(Exception):
    """Damage the walk itself found (a chunk past the end of the file)."""

    def __init__(self, msg: str, offset: int | None):
        super().__init__(msg)
        self.offset = offset


class _OpenFailed(Exception):
    """libhdf5 refused to open the file at all."""


class _NeedsChild(Exception):
    """A checksummed file holds variable-length attribute values: they live in the global heap, which has no
    checksum."""


def _walk(path: str, heap_ok: bool = True) -> Hdf5Layout | _OpenFailed:
    """Read every piece of metadata the readers will touch (and the rest); stop at the first error.

    With ``heap_ok`` false, raise :class:`_NeedsChild` before reading a value from the global heap.
    """
    import h5py

    superblock = superblock_version(path)
    size = os.path.getsize(path)
    try:
        f = h5py.File(path, "r")
    except Exception as e:  # noqa: BLE001 - libhdf5 errors arrive as OSError, RuntimeError, KeyError, ValueError
        return _OpenFailed(str(e))
    groups, datasets, attrs = {"/"}, {}, {}
    where, error, offset = "the root group's attributes", None, None
    names: list[str] = []
    try:
        attrs["/"] = _read_attrs(f, heap_ok)
        where = "the group tree"

        def collect(name, _obj=None):
            names.append(name)
            return True if len(names) >= MAX_OBJECTS else None

        f.visit(collect)
        for name in names:
            if isinstance(name, bytes):  # h5py hands out names that are not UTF-8 as bytes
                raise _Damage(f"object name {name!r} is not UTF-8 text (a damaged link?)", None)
            where = key = "/" + name
            obj = f.get(name)
            if obj is None:  # a dangling soft or external link
                continue
            if isinstance(obj, h5py.Dataset):
                datasets[key] = _dataset_layout(obj)
                attrs[key] = _read_attrs(obj, heap_ok)
                _check_chunks(obj, size, key)
            else:
                groups.add(key)
                attrs[key] = _read_attrs(obj, heap_ok)
    except _NeedsChild:
        raise
    except _Damage as e:
        error, offset = f"corrupt HDF5 file: {e}", e.offset
    except Exception as e:  # noqa: BLE001 - see above; any error means a damaged structure
        error = f"corrupt HDF5 file ({where}): {e or type(e).__name__}"
    finally:
        f.close()
    return Hdf5Layout(str(path), -1 if superblock is None else superblock, frozenset(groups), datasets, attrs,
                      truncated=len(names) >= MAX_OBJECTS, error=error, error_offset=offset)


def _read_attrs(obj, heap_ok: bool) -> dict[str, object]:
    out = {}
    for name in obj.attrs.keys():
        aid = obj.attrs.get_id(name)
        if not heap_ok and _uses_global_heap(aid.get_type()):
            raise _NeedsChild(name)
        n = int(np.prod(aid.shape, dtype=np.int64)) if aid.shape else 1
        nbytes = n * max(1, aid.dtype.itemsize)
        if nbytes > MAX_ATTRIBUTE_BYTES:
            raise ValueError(f"attribute {name!r} claims {nbytes} bytes")
        out[name] = _plain(obj.attrs[name])
    return out


def _uses_global_heap(tid) -> bool:
    """Whether values of HDF5 type ``tid`` are (or point into) global-heap objects."""
    from h5py import h5t

    cls = tid.get_class()
    if cls == h5t.STRING:
        return tid.is_variable_str()
    if cls in (h5t.VLEN, h5t.REFERENCE):
        return True
    if cls == h5t.COMPOUND:
        return any(_uses_global_heap(tid.get_member_type(i)) for i in range(tid.get_nmembers()))
    if cls == h5t.ARRAY:
        return _uses_global_heap(tid.get_super())
    return False


def _dataset_layout(ds) -> DatasetLayout:
    dcpl = ds.id.get_create_plist()
    filters = []
    for i in range(dcpl.get_nfilters()):
        fid, _flags, _vals, fname = dcpl.get_filter(i)
        filters.append((int(fid), fname.decode("ascii", "replace") if isinstance(fname, bytes) else str(fname)))
    stored_chunks = ds.id.get_num_chunks() if ds.chunks is not None else 0
    stored_bytes = 0 if ds.chunks is not None else ds.id.get_storage_size()
    return DatasetLayout(tuple(ds.shape), ds.dtype, ds.chunks, tuple(filters), stored_chunks, stored_bytes)


def _check_chunks(ds, file_size: int, key: str) -> None:
    """Every chunk (or the contiguous data) must lie inside the file.

    One pass over the whole chunk index (B-tree or extensible array): damage there
    would otherwise first be met by a data read in this process.
    """
    if ds.chunks is not None:
        most = int(np.prod([-(-n // c) for n, c in zip(ds.shape, ds.chunks)], dtype=np.int64))
        seen = [0]

        def check(info):
            seen[0] += 1
            if seen[0] > most:
                raise _Damage(f"{key}: its chunk index lists more than the {most} chunks its shape allows "
                              "(a loop in a corrupt B-tree?)", None)
            if info.byte_offset is not None and info.byte_offset + info.size > file_size:
                raise _Damage(f"{key}: chunk at {info.chunk_offset} ({info.size} bytes at byte {info.byte_offset}) "
                              "lies past the end of the file (truncated?)", info.byte_offset)

        ds.id.chunk_iter(check)
        return
    offset = ds.id.get_offset()
    if offset is not None and offset + ds.id.get_storage_size() > file_size:
        raise _Damage(f"{key}: its data ({ds.id.get_storage_size()} bytes at byte {offset}) lies past the end of "
                      "the file (truncated?)", offset)


def _walk_in_child(path: str) -> Hdf5Layout | _OpenFailed:
    """:func:`_walk` in a forked child; a signal or a timeout becomes :class:`CorruptHdf5Error`."""
    if not hasattr(os, "fork"):
        return _walk_in_subprocess(path)
    from h5py._objects import phil

    rfd, wfd = os.pipe()
    # h5py serialises every libhdf5 call under `phil`: holding it while forking means no other
    # thread is inside libhdf5 (or holds its lock) in the copy the child starts from.
    with phil:
        pid = os.fork()
    if pid == 0:  # child: walk, send the result as JSON, never return into the parent's code
        os.close(rfd)
        try:
            gc.disable()  # a collection would touch (and copy) every page of the parent's heap
            _quiet_child()
            payload = _encode(_walk(path))
            view = memoryview(payload)
            while view:
                view = view[os.write(wfd, view):]
        finally:
            os._exit(0)
    os.close(wfd)
    chunks, status = [], None
    timeout = WALK_TIMEOUT_S + os.path.getsize(path) / WALK_BYTES_PER_S
    deadline = time.monotonic() + timeout
    try:
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                status = "timeout"
                break
            ready, _, _ = select.select([rfd], [], [], left)
            if ready:
                data = os.read(rfd, 1 << 16)
                if not data:
                    break
                chunks.append(data)
    except BaseException:  # Ctrl-C while waiting: take the child down too
        status = "interrupted"
        raise
    finally:
        os.close(rfd)
        if status is not None:
            os.kill(pid, signal.SIGKILL)
            _reap(pid)
    if status == "timeout":
        raise CorruptHdf5Error(path, f"libhdf5 did not finish reading the file's structure in {timeout:.0f} s "
                                     "(a loop in corrupt metadata?); the file is corrupt")
    # Reaped now, not later: a zombie left behind would surprise a caller's own os.wait().
    wstatus = _reap(pid)
    result = _decode_sent(b"".join(chunks))
    if result is not None:
        return result
    if wstatus is not None and os.WIFSIGNALED(wstatus):
        raise CorruptHdf5Error(path, f"libhdf5 crashed ({_signal_name(os.WTERMSIG(wstatus))}) reading the file's "
                                     "structure; the file is corrupt")
    raise CorruptHdf5Error(path, "libhdf5 stopped while reading the file's structure; the file is corrupt")


def _decode_sent(payload: bytes):
    if not payload:
        return None
    try:
        return _decode(payload)
    except ValueError:  # a child that died between writes
        return None


# The walk's result crosses the process boundary as JSON: data, never code (no pickle).
def _tag(v):
    """An attribute value (as :func:`_plain` leaves it) as JSON data; the types JSON lacks are tagged."""
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    if isinstance(v, bytes):
        return {"bytes": base64.b64encode(v).decode("ascii")}
    if isinstance(v, complex):
        return {"complex": [v.real, v.imag]}
    if isinstance(v, tuple):
        return {"tuple": [_tag(x) for x in v]}
    if isinstance(v, list):
        return [_tag(x) for x in v]
    if isinstance(v, (np.generic, np.ndarray)):
        return _tag(_plain(v))
    return {"repr": repr(v)}  # an object reference and the like: named, not carried


def _untag(v):
    if isinstance(v, list):
        return [_untag(x) for x in v]
    if isinstance(v, dict):
        ((kind, val),) = v.items()
        if kind == "bytes":
            return base64.b64decode(val)
        if kind == "complex":
            return complex(*val)
        if kind == "tuple":
            return tuple(_untag(x) for x in val)
        return val
    return v


def _encode(result: "Hdf5Layout | _OpenFailed") -> bytes:
    if isinstance(result, _OpenFailed):
        return json.dumps({"open_failed": str(result)}).encode()
    return json.dumps({
        "path": result.path,
        "superblock": result.superblock,
        "groups": sorted(result.groups),
        "datasets": {
            k: {"shape": list(d.shape), "dtype": _dtype_descr(d.dtype),
                "chunks": None if d.chunks is None else list(d.chunks), "filters": [list(f) for f in d.filters],
                "stored_chunks": d.stored_chunks, "stored_bytes": d.stored_bytes}
            for k, d in result.datasets.items()
        },
        "attrs": {k: {name: _tag(v) for name, v in a.items()} for k, a in result.attrs.items()},
        "truncated": result.truncated,
        "error": result.error,
        "error_offset": result.error_offset,
    }).encode()


def _decode(payload: bytes) -> "Hdf5Layout | _OpenFailed":
    """What :func:`_encode` wrote; ValueError when it is not that (a child cut off mid-write)."""
    try:
        d = json.loads(payload)
        if "open_failed" in d:
            return _OpenFailed(d["open_failed"])
        datasets = {
            k: DatasetLayout(
                tuple(v["shape"]),
                np.lib.format.descr_to_dtype(_descr(v["dtype"])),
                None if v["chunks"] is None else tuple(v["chunks"]),
                tuple((int(i), str(n)) for i, n in v["filters"]),
                int(v["stored_chunks"]),
                int(v["stored_bytes"]),
            )
            for k, v in d["datasets"].items()
        }
        attrs = {k: {name: _untag(v) for name, v in a.items()} for k, a in d["attrs"].items()}
        return Hdf5Layout(d["path"], int(d["superblock"]), frozenset(d["groups"]), datasets, attrs,
                          truncated=bool(d["truncated"]), error=d["error"], error_offset=d["error_offset"])
    except (KeyError, TypeError, AttributeError) as e:
        raise ValueError(f"not a walk result: {e}") from None


def _without_metadata(dtype: np.dtype) -> np.dtype:
    """The same layout without h5py's marks (numpy < 2 writes them into nested fields' descriptions)."""
    if dtype.names is not None:
        return np.dtype({
            "names": list(dtype.names),
            "formats": [_without_metadata(dtype.fields[n][0]) for n in dtype.names],
            "offsets": [dtype.fields[n][1] for n in dtype.names],
            "itemsize": dtype.itemsize,
        })
    if dtype.subdtype is not None:
        base, shape = dtype.subdtype
        return np.dtype((_without_metadata(base), shape))
    return np.dtype(dtype.str) if dtype.metadata else dtype


def _dtype_descr(dtype: np.dtype):
    with warnings.catch_warnings():  # h5py's marks on object dtypes (vlen str) are not carried
        warnings.simplefilter("ignore", UserWarning)
        return np.lib.format.dtype_to_descr(_without_metadata(dtype))


def _descr(v):
    """A dtype description as numpy wrote it (JSON turned its tuples into lists)."""
    if isinstance(v, list):
        return [tuple(_descr(x) if isinstance(x, list) and i == 1 else (tuple(x) if isinstance(x, list) else x)
                      for i, x in enumerate(f)) for f in v]
    return v


def _reap(pid: int) -> int | None:
    """Wait for the child; its status, or None where SIGCHLD is ignored (the kernel reaped it)."""
    try:
        return os.waitpid(pid, 0)[1]
    except ChildProcessError:
        return None


def _signal_name(number: int) -> str:
    try:
        return signal.Signals(number).name
    except ValueError:
        return f"signal {number}"


def _quiet_child() -> None:
    """No core file, no faulthandler report, no library chatter from the child."""
    try:
        import resource

        resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
    except (ImportError, ValueError, OSError):
        pass
    import faulthandler

    faulthandler.disable()
    null = os.open(os.devnull, os.O_WRONLY)
    os.dup2(null, 1)
    os.dup2(null, 2)
    os.close(null)


def _walk_in_subprocess(path: str) -> Hdf5Layout | _OpenFailed:
    """Where there is no fork (Windows): the same walk in a fresh interpreter (slower: it imports h5py)."""
    import subprocess

    code = (
        "import sys; from evsort.inspection.io.hdf5_guard import _encode, _walk; "
        "sys.stdout.buffer.write(_encode(_walk(sys.argv[1])))"
    )
    try:
        res = subprocess.run([sys.executable, "-c", code, path], capture_output=True,
                             timeout=10 + WALK_TIMEOUT_S + os.path.getsize(path) / WALK_BYTES_PER_S)
    except subprocess.TimeoutExpired:
        raise CorruptHdf5Error(
            path, "libhdf5 did not finish reading the file's structure; the file is corrupt"
        ) from None
    if res.returncode != 0:
        how = _signal_name(-res.returncode) if res.returncode < 0 else f"exit status {res.returncode:#x}"
        raise CorruptHdf5Error(path, f"libhdf5 crashed ({how}) reading the file's structure; the file is corrupt")
    return _decode(res.stdout)


_cache: OrderedDict[tuple, Hdf5Layout | FormatError] = OrderedDict()


def _identity(path: Path) -> tuple:
    st = path.stat()
    return (str(path.resolve()), st.st_ino, st.st_size, st.st_mtime_ns)


def inspect(path, *, partial: bool = False) -> Hdf5Layout:
    """The structure of the HDF5 file ``path``, walked where a crash cannot hurt this process.

    Parameters
    ----------
    path : path-like
        The file.
    partial : bool
        Return the layout read up to an HDF5 error (see :attr:`Hdf5Layout.error`) instead of
        raising it: format sniffers recognise a damaged file of theirs by what was read.

    Raises
    ------
    CorruptHdf5Error
        libhdf5 crashed or hung on the file: no code in this process may open it.
    FormatError
        Not an HDF5 file, libhdf5 cannot open it, or (unless ``partial``) the walk met damage.
    """
    path = Path(path)
    try:
        key = _identity(path)
    except OSError as e:
        raise FormatError(path, f"cannot open: {e.strerror}") from None
    with _lock:
        hit = _cache.get(key)
        if hit is not None:
            _cache.move_to_end(key)
    if hit is None:
        hit = _inspect_uncached(path)
        with _lock:
            _cache[key] = hit
            while len(_cache) > _CACHE_SIZE:
                _cache.popitem(last=False)
    if isinstance(hit, FormatError):
        raise type(hit)(hit.path, hit.reason, offset=hit.offset)
    if hit.error is not None and not partial:
        raise FormatError(path, hit.error, offset=hit.error_offset)
    return hit


def _inspect_uncached(path: Path) -> Hdf5Layout | FormatError:
    try:
        version = superblock_version(path)
    except OSError as e:
        return FormatError(path, f"cannot open: {e.strerror}")
    if version is None:
        return FormatError(path, "not an HDF5 file (no HDF5 signature)", offset=0)
    try:
        result = None
        if version >= 2:  # checksummed metadata: safe in this process unless it needs the global heap
            try:
                result = _walk(str(path), heap_ok=False)
            except _NeedsChild:
                pass
        if result is None:
            result = _walk_in_child(str(path))
            if isinstance(result, Hdf5Layout):
                result = replace(result, walked_in_child=True)
    except CorruptHdf5Error as e:
        return e
    if isinstance(result, _OpenFailed):
        return FormatError(path, f"cannot open HDF5 file: {result}", offset=0)
    return result


def forget(path) -> None:
    """Drop cached walks of ``path`` (a writer replaced it)."""
    target = str(Path(path).resolve())
    with _lock:
        for key in [k for k in _cache if k[0] == target]:
            del _cache[key]
