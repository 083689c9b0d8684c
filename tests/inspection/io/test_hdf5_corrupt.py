"""Corrupt HDF5 files are FormatErrors, never a libhdf5 crash of the evsort process.

Files without metadata checksums (superblock 0: evsort files written before
the 1.10 format, Metavision files) get their structure walked in a child
process (:mod:`evsort.inspection.io.hdf5_guard`); files evsort writes now are
checksummed and walked in-process. The bit flips below crash libhdf5 2.0 when
the file is opened unguarded (``tests`` check that first and skip where a
different libhdf5 does not crash on them); ``evsort info`` must answer each
with one line on stderr and exit code 2.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from evsort.inspection.errors import FormatError
from evsort.inspection.events import Events
from evsort.inspection.io import detect_format, hdf5_guard, open_recording
from evsort.inspection.io.evsort_hdf5 import EVENT_CHUNK, EvsortHdf5Writer
from evsort.inspection.io.hdf5_guard import CorruptHdf5Error

_CD = np.dtype(
    {"names": ["x", "y", "p", "t"], "formats": ["<u2", "<u2", "<i2", "<i8"], "offsets": [0, 2, 4, 8], "itemsize": 16}
)
_TRIG = np.dtype({"names": ["p", "t", "id"], "formats": ["<i2", "<i8", "<i2"], "offsets": [0, 8, 16], "itemsize": 24})


def _columns(n=3000, w=128, h=96, seed=4):
    rng = np.random.default_rng(seed)
    t = np.sort(rng.integers(0, 600, n)).astype(np.int64)
    return t, rng.integers(0, w, n).astype(np.uint16), rng.integers(0, h, n).astype(np.uint16), \
        np.where(rng.integers(0, 2, n) > 0, 1, -1).astype(np.int8)


def legacy_evsort_file(path: Path) -> Path:
    """An evsort HDF5 file as evsort wrote them before the checksummed format.

    HDF5's earliest format (superblock 0, no metadata checksums), text attributes
    as variable-length strings (global heap), gzip + shuffle without Fletcher-32.
    """
    t, x, y, p = _columns()
    with h5py.File(path, "w") as h:
        h.attrs["format"] = "evsort-events"
        h.attrs["version"] = 1
        h.attrs["width"] = 128
        h.attrs["height"] = 96
        h.attrs["metadata"] = "{}"
        g = h.create_group("events")
        for name, col in zip("txyp", (t, x, y, p)):
            g.create_dataset(name, data=col, maxshape=(None,), chunks=(EVENT_CHUNK,), compression="gzip",
                             compression_opts=1, shuffle=True)
        h.attrs["event_count"] = len(t)
        h.attrs["t_start"] = int(t[0])
        h.attrs["t_end"] = int(t[-1])
    return path


def metavision_file(path: Path) -> Path:
    """A Prophesee/Metavision-layout HDF5 file (superblock 0, gzip instead of the ECF codec)."""
    t, x, y, p = _columns(w=640, h=480, seed=5)
    cd = np.zeros(len(t), _CD)
    cd["x"], cd["y"], cd["p"], cd["t"] = x, y, p > 0, t
    trig = np.zeros(3, _TRIG)
    trig["t"], trig["p"], trig["id"] = [t[0], t[len(t) // 2], t[-1]], [1, 0, 1], [0, 2, 1]
    with h5py.File(path, "w") as f:
        f.attrs["version"] = "1.0"
        f.attrs["geometry"] = "640x480"
        f.attrs["serial_number"] = "00001234"
        f.create_dataset("CD/events", data=cd, chunks=(1024,), maxshape=(None,), compression="gzip")
        f.create_dataset("CD/indexes", data=np.zeros(2, [("id", "<u8"), ("ts", "<i8")]))
        f.create_dataset("EXT_TRIGGER/events", data=trig, chunks=(16,), maxshape=(None,), compression="gzip")
    return path


def _flipped(src: Path, dst: Path, flips) -> Path:
    data = bytearray(src.read_bytes())
    for pos, bit in flips:
        data[pos] ^= 1 << bit
    dst.write_bytes(bytes(data))
    return dst


_UNGUARDED_WALK = (
    "import sys, h5py\n"
    "def walk(obj):\n"
    "    for k in obj.attrs: obj.attrs[k]\n"
    "    if isinstance(obj, h5py.Dataset):\n"
    "        obj.id.chunk_iter(lambda info: None) if obj.chunks else None\n"
    "        obj[:]\n"
    "    else:\n"
    "        for k in obj: walk(obj[k])\n"
    "try:\n"
    "    with h5py.File(sys.argv[1], 'r') as f: walk(f)\n"
    "except Exception: pass\n"
)


def _crashes_libhdf5(path: Path) -> bool:
    """Whether plain h5py, reading the whole file in a child, dies from a signal."""
    res = subprocess.run([sys.executable, "-c", _UNGUARDED_WALK, str(path)], capture_output=True, timeout=60)
    return res.returncode < 0


def _evsort_info(path: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "evsort.app", "info", str(path)], capture_output=True, text=True, timeout=120
    )


def _hangs_libhdf5(path: Path, seconds: float = 5.0) -> bool:
    """Whether plain h5py, reading the whole file in a child, is still busy after ``seconds``."""
    try:
        subprocess.run([sys.executable, "-c", _UNGUARDED_WALK, str(path)], capture_output=True, timeout=seconds)
    except subprocess.TimeoutExpired:
        return True
    return False


# Bit flips (byte, bit) of the files above on which libhdf5 2.0 segfaults or loops, found by flipping one bit
# of every byte one at a time (see docs/formats.md, "Corrupt HDF5 files"): global-heap lengths, B-tree and
# symbol-table nodes, object-header messages.
CORRUPTIONS = [
    ("legacy", (849, 1), "crash"),
    ("legacy", (1097, 1), "crash"),
    ("legacy", (2073, 1), "hang"),
    ("metavision", (849, 1), "crash"),
    ("metavision", (929, 1), "crash"),
    ("metavision", (1009, 1), "crash"),
    ("metavision", (2097, 1), "hang"),
]
_WRITE = {"legacy": legacy_evsort_file, "metavision": metavision_file}
_READER = {"legacy": "evsort-hdf5", "metavision": "prophesee_hdf5"}


def _one_error_line(res: subprocess.CompletedProcess, path: Path) -> str:
    assert res.returncode == 2, (res.returncode, res.stderr)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and str(path) in lines[0], res.stderr
    assert "Traceback" not in res.stderr
    return lines[0]


@pytest.mark.parametrize("kind, flip, effect", CORRUPTIONS, ids=[f"{k}-{p}.{b}-{e}" for k, (p, b), e in CORRUPTIONS])
def test_flips_that_crash_or_hang_libhdf5_are_one_line_format_errors(tmp_path, monkeypatch, kind, flip, effect):
    src = _WRITE[kind](tmp_path / f"src_{kind}.h5")
    bad = _flipped(src, tmp_path / f"bad_{kind}.h5", [flip])
    if not (_crashes_libhdf5(bad) if effect == "crash" else _hangs_libhdf5(bad)):
        pytest.skip(f"this libhdf5 does not {effect} on this flip (the table was measured with libhdf5 2.0)")
    if effect == "crash":
        line = _one_error_line(_evsort_info(bad), bad)
        assert "libhdf5 crashed (SIGSEGV) reading the file's structure; the file is corrupt" in line
    else:  # no 15 s wait for `evsort info`: the same path in this process, with a short timeout
        monkeypatch.setattr(hdf5_guard, "WALK_TIMEOUT_S", 1.0)
    # in this process: an error, not a crash, whether found by detection or by the reader itself
    with pytest.raises(CorruptHdf5Error):
        detect_format(bad)
    hdf5_guard.forget(bad)
    with pytest.raises(CorruptHdf5Error):
        open_recording(bad, _READER[kind])


def test_valid_files_read_the_same_through_the_guard(tmp_path):
    t, x, y, p = _columns()
    legacy = legacy_evsort_file(tmp_path / "legacy.h5")
    current = tmp_path / "current.h5"
    with EvsortHdf5Writer(current, 128, 96) as w:
        w.write(Events(t, x, y, p, 128, 96))
    assert hdf5_guard.superblock_version(legacy) == 0 and hdf5_guard.superblock_version(current) == 3
    assert hdf5_guard.inspect(legacy).walked_in_child and not hdf5_guard.inspect(current).walked_in_child
    for path in (legacy, current):
        with open_recording(path) as r:
            assert (
                r.format == "evsort-hdf5" and r.info.event_count == len(t) and r.info.duration_us == int(t[-1] - t[0])
            )
            assert r.read_all().events == Events(t, x, y, p, 128, 96)
    mv = metavision_file(tmp_path / "mv.hdf5")
    with open_recording(mv) as r:
        assert r.format == "prophesee_hdf5" and (r.width, r.height) == (640, 480) and r.info.event_count == len(t)
        assert len(r.read_all().triggers) == 3


def test_layout_describes_the_structure(tmp_path):
    layout = hdf5_guard.inspect(metavision_file(tmp_path / "mv.hdf5"))
    assert layout.superblock == 0 and layout.groups == {"/", "/CD", "/EXT_TRIGGER"}
    cd = layout.dataset("CD/events")
    assert cd.shape == (3000,) and cd.dtype == _CD and cd.chunks == (1024,) and cd.stored_chunks == 3
    assert [name for _, name in cd.filters] == ["deflate"]
    assert layout.root_attr_text("geometry") == "640x480" and layout.attrs["/"]["serial_number"] == "00001234"


def test_current_writer_files_are_checksummed(tmp_path):
    """A flip in any metadata block of a file evsort writes is a checksum error libhdf5 reports itself."""
    path = tmp_path / "c.h5"
    t, x, y, p = _columns()
    with EvsortHdf5Writer(path, 128, 96, metadata={"camera": "x" * 40}) as w:
        w.write(Events(t, x, y, p, 128, 96))
    data = path.read_bytes()
    root = data.find(b"OHDR")  # the first version-2 object header: the root group
    assert root > 0 and data.find(b"FRHP") < 0  # attributes live in checksummed object headers
    for pos in (9, root + 8, data.find(b"camera")):  # superblock, root object header, the metadata attribute's text
        bad = _flipped(path, tmp_path / f"bad{pos}.h5", [(pos, 0)])
        with pytest.raises(FormatError):
            with open_recording(bad) as r:
                r.read_all()


def test_flipped_chunk_payload_fails_its_checksum_even_uncompressed(tmp_path):
    path = tmp_path / "raw.h5"
    t, x, y, p = _columns()
    with EvsortHdf5Writer(path, 128, 96, compression=None) as w:
        w.write(Events(t, x, y, p, 128, 96))
    with h5py.File(path) as h:
        at = h["events/x"].id.get_chunk_info(0).byte_offset
    bad = _flipped(path, tmp_path / "bad.h5", [(at + 100, 3)])
    with pytest.raises(FormatError, match="cannot read data"):
        open_recording(bad).read_all()


def test_a_truncated_file_names_the_missing_chunk(tmp_path):
    src = legacy_evsort_file(tmp_path / "legacy.h5")
    with h5py.File(src) as h:
        ci = h["events/p"].id.get_chunk_info(0)
    data = bytearray(src.read_bytes()[: ci.byte_offset + ci.size - 1])
    cut = tmp_path / "cut.h5"
    cut.write_bytes(bytes(data))
    with pytest.raises(FormatError, match="truncated file"):  # libhdf5 compares the size with the superblock's
        open_recording(cut)
    data[40:48] = len(data).to_bytes(8, "little")  # a superblock (version 0) that agrees with the cut
    cut.write_bytes(bytes(data))
    with pytest.raises(FormatError, match=r"/events/p: chunk .* past the end of the file") as e:
        open_recording(cut)
    assert e.value.offset == ci.byte_offset


def test_a_dataspace_claiming_unwritten_rows_is_an_error_not_a_long_read(tmp_path):
    """A flipped bit in EXT_TRIGGER/events' dataspace makes it 2**33 + 3 records long (fill values)."""
    bad = _flipped(metavision_file(tmp_path / "mv.hdf5"), tmp_path / "bad.hdf5", [(25401, 1)])
    with h5py.File(bad) as f:
        if f["EXT_TRIGGER/events"].shape != (2**33 + 3,):
            pytest.skip("this HDF5 build lays the file out differently")
    assert detect_format(bad) == "prophesee_hdf5"
    with pytest.raises(
        FormatError, match=r"/EXT_TRIGGER/events claims 8589934595 rows but its stored data holds at most 16"
    ):
        open_recording(bad)


# the guard's mechanism, independent of what a given libhdf5 crashes on -----------------------------
def _segfault(path):
    os.kill(os.getpid(), signal.SIGSEGV)


def _hang(path):
    time.sleep(60)


@pytest.mark.parametrize("walk, message", [(_segfault, r"libhdf5 crashed \(SIGSEGV\)"), (_hang, "did not finish")])
def test_a_walk_that_dies_or_hangs_is_a_corrupt_hdf5_error(tmp_path, monkeypatch, walk, message):
    path = legacy_evsort_file(tmp_path / "legacy.h5")
    monkeypatch.setattr(hdf5_guard, "_walk", walk)
    monkeypatch.setattr(hdf5_guard, "WALK_TIMEOUT_S", 0.5)
    with pytest.raises(CorruptHdf5Error, match=message):
        hdf5_guard.inspect(path)
    # detection stops there too: nothing in this process opens the file after the child died
    monkeypatch.setattr(h5py, "File", None)
    with pytest.raises(CorruptHdf5Error, match=message):
        detect_format(path)


def test_one_walk_per_file_version(tmp_path, monkeypatch):
    path = legacy_evsort_file(tmp_path / "legacy.h5")
    calls = []
    real = hdf5_guard._walk_in_child
    monkeypatch.setattr(hdf5_guard, "_walk_in_child", lambda p: calls.append(p) or real(p))
    with open_recording(path) as r:  # detection (two sniffers) and the reader share one walk
        r.read_all()
    assert len(calls) == 1
    with EvsortHdf5Writer(path, 4, 4) as w:  # a rewritten file is walked afresh
        w.write(Events(np.array([1, 2]), np.array([0, 1]), np.array([1, 0]), np.array([1, -1]), 4, 4))
    legacy_evsort_file(path)
    assert open_recording(path).info.event_count == 3000 and len(calls) == 2


def test_forking_while_another_thread_reads_hdf5(tmp_path):
    """The child starts from a copy of this process taken while no thread is inside libhdf5."""
    busy = legacy_evsort_file(tmp_path / "busy.h5")
    stop = threading.Event()

    def read_loop():
        while not stop.is_set():
            with h5py.File(busy) as h:
                h["events/t"][:]

    th = threading.Thread(target=read_loop, daemon=True)
    th.start()
    try:
        for i in range(20):
            path = metavision_file(tmp_path / f"mv{i}.hdf5")
            assert hdf5_guard.inspect(path).has_dataset("CD/events")
    finally:
        stop.set()
        th.join()


@pytest.mark.parametrize("libver, attr, in_child", [
    ("earliest", np.bytes_(b"fixed"), True),  # superblock 0: no checksums at all
    ("v110", np.bytes_(b"fixed"), False),  # checksummed, nothing in the global heap
    ("v110", "variable-length", True),  # checksummed, but the text lives in the unchecksummed global heap
    ("v110", np.array([(1, "x")], dtype=[("n", "i4"), ("s", h5py.string_dtype())]), True),  # ... inside a compound
])
def test_walked_in_a_child_where_libhdf5_checks_no_checksum(tmp_path, libver, attr, in_child):
    path = tmp_path / "f.h5"
    with h5py.File(path, "w", libver=libver) as f:
        f.create_dataset("g/d", data=np.arange(10), chunks=(4,)).attrs["a"] = attr
    layout = hdf5_guard.inspect(path)
    assert layout.walked_in_child == in_child
    assert layout.dataset("g/d").stored_chunks == 3 and "a" in layout.attrs["/g/d"]


def test_without_fork_the_walk_runs_in_a_fresh_interpreter(tmp_path, monkeypatch):
    """Windows has no fork: the same walk in ``python -c``, slower but as safe."""
    good = legacy_evsort_file(tmp_path / "good.h5")
    bad = _flipped(good, tmp_path / "bad.h5", [(849, 1)])
    monkeypatch.delattr(os, "fork")
    layout = hdf5_guard.inspect(good)
    assert layout.walked_in_child and layout.root_attr_text("format") == "evsort-events"
    assert layout.dataset("events/t").stored_chunks == 1
    if _crashes_libhdf5(bad):
        with pytest.raises(CorruptHdf5Error, match=r"libhdf5 crashed \(SIGSEGV\)"):
            hdf5_guard.inspect(bad)


@pytest.fixture(scope="module")
def unchecksummed_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("unchecksummed")
    return {
        "legacy": legacy_evsort_file(d / "legacy.h5").read_bytes(),
        "metavision": metavision_file(d / "mv.hdf5").read_bytes(),
    }


@pytest.mark.parametrize("kind", ["legacy", "metavision"])
@settings(max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(flips=st.lists(st.tuples(st.integers(0, 12_000), st.integers(0, 7)), min_size=1, max_size=4),
       cut=st.one_of(st.none(), st.integers(0, 40_000)))
def test_random_metadata_flips_of_unchecksummed_files_are_errors_or_events(
    unchecksummed_files, tmp_path, kind, flips, cut
):
    """In this process (a crash here kills pytest: the point). The first 12 kB are mostly metadata;
    some examples also cut the file short (the fuzz test of every format cuts checksummed files only)."""
    data = bytearray(unchecksummed_files[kind])
    for pos, bit in flips:
        data[pos % len(data)] ^= 1 << bit
    if cut is not None:
        del data[cut:]
    path = tmp_path / f"{kind}-{abs(hash((tuple(flips), cut)))}.h5"
    path.write_bytes(bytes(data))
    monkey = pytest.MonkeyPatch()
    monkey.setattr(hdf5_guard, "WALK_TIMEOUT_S", 3.0)  # hangs of libhdf5 end as errors sooner
    try:
        with open_recording(path) as r:
            r.read_all()
    except FormatError as e:
        assert "\n" not in str(e)
    finally:
        monkey.undo()
        path.unlink()


def test_a_link_name_that_is_not_utf8_is_named(tmp_path):
    """Flipping bit 7 of a letter of 'EXT_TRIGGER' (byte 735) leaves a name h5py returns as bytes."""
    bad = _flipped(metavision_file(tmp_path / "mv.hdf5"), tmp_path / "bad.hdf5", [(735, 7)])
    with pytest.raises(FormatError, match=r"object name b'EXT_TRI\\xc7GER' is not UTF-8 text"):
        open_recording(bad)


def test_children_are_reaped(tmp_path):
    """No zombie is left for a caller's own os.wait() to trip over."""
    psutil = pytest.importorskip("psutil")
    path = metavision_file(tmp_path / "mv.hdf5")
    for _ in range(20):
        hdf5_guard.forget(path)
        assert hdf5_guard.inspect(path).walked_in_child
    assert not [c for c in psutil.Process().children() if c.status() == psutil.STATUS_ZOMBIE]


def test_the_walk_crosses_the_process_boundary_as_data(tmp_path):
    """The child's result is JSON (no pickle): every attribute and dtype kind comes back equal."""
    import json

    import h5py

    p = tmp_path / "odd.h5"
    cd = np.dtype(
        {
            "names": ["x", "y", "p", "t"],
            "formats": ["<u2", "<u2", "<i2", "<i8"],
            "offsets": [0, 2, 4, 8],
            "itemsize": 16,
        }
    )
    with h5py.File(p, "w") as f:
        f.attrs["c"] = 1 + 2j
        f.attrs["v"] = np.array([1.5, 2.5])
        f.attrs["s"] = "text"
        f.attrs["b"] = np.bytes_(b"\x00\xffab")
        f.attrs["rec"] = np.zeros(1, [("a", "<i4"), ("b", "<f8")])[0]
        f.create_dataset("CD/events", data=np.zeros(10, cd), chunks=(4,), maxshape=(None,))
        f.create_dataset("nested", data=np.zeros(3, [("a", "<f4", (3,)), ("b", [("c", "<i2"), ("d", "S3")])]))
        f.create_dataset("vs", data=np.array(["a", "bb"], dtype=h5py.string_dtype()))
    walked = hdf5_guard._walk(str(p))
    sent = hdf5_guard._encode(walked)
    json.loads(sent)  # plain JSON
    back = hdf5_guard._decode(sent)
    assert back == walked
    assert back.attrs["/"]["b"] == b"\x00\xffab" and back.attrs["/"]["c"] == 1 + 2j
    assert back.dataset("CD/events").dtype == cd
    with pytest.raises(ValueError):
        hdf5_guard._decode(sent[: len(sent) // 2])
    assert hdf5_guard._decode_sent(sent[:10]) is None
