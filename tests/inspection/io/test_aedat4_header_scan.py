"""The compiled header pass (``fastpath._header_scan``) against the checked one, on clean and damaged headers."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from evsort.inspection.errors import FormatError
from evsort.inspection.events import Events
from evsort.inspection.io import open_recording
from evsort.inspection.io.aedat4 import Aedat4Writer
from evsort.inspection.io.aedat4 import reader as reader_module
from evsort.inspection.io.aedat4._schema import decode_header, encode_header
from evsort.inspection.io.aedat4.fastpath import _header_scan
from evsort.inspection.io.aedat4.fastpath import header as header_module
from evsort.inspection.io.aedat4.fastpath._info import StreamDecl, build_info

REAL = ["aedat4/davis346_trimmed_eventvisionlib_sample.aedat4", "aedat4/dvxplorer_320x240_tonic_sample.aedat4"]


def _small_file(path, n=500):
    rng = np.random.default_rng(1)
    ev = Events(np.sort(rng.integers(0, 10_000, n)), rng.integers(0, 64, n), rng.integers(0, 48, n),
                np.where(rng.random(n) < 0.5, 1, -1), 64, 48)
    with Aedat4Writer(path, 64, 48, metadata={"camera": "test"}) as w:
        w.write(ev)
    return path


def _outcome(path, *, fast: bool, monkeypatch):
    """What opening and streaming ``path`` gives: its description and event count, or the error's words."""
    with monkeypatch.context() as m:
        calls = []
        real = _header_scan.scan_header

        def scan(*a):
            calls.append(1)
            return real(*a) if fast else _header_scan.DECLINED

        m.setattr(header_module, "scan_header", scan)
        try:
            with reader_module.Aedat4Reader(path) as r:
                info = r.info
                got = ("ok", info.width, info.height, info.event_count, info.duration_us, info.metadata,
                       sum(len(e) for e in r.events()))
        except FormatError as e:
            got = ("error", str(e))
        assert calls, "the reader did not ask the compiled pass"
        return got


def _took_fast(data: bytes) -> bool:
    fields = np.empty(5, np.int64)
    rows = np.empty((64, 16), np.int64)
    return _header_scan.scan_header(np.frombuffer(data, np.uint8), 64 << 20, fields, rows) >= 0


@pytest.mark.parametrize("rel", REAL)
def test_real_headers_take_the_compiled_pass_and_read_the_same(real, rel, monkeypatch):
    path = real(rel)
    assert _took_fast(path.read_bytes()[:8192])
    assert _outcome(path, fast=True, monkeypatch=monkeypatch) == _outcome(path, fast=False, monkeypatch=monkeypatch)


def test_evsort_files_take_the_compiled_pass(tmp_path, monkeypatch):
    path = _small_file(tmp_path / "a.aedat4")
    assert _took_fast(path.read_bytes())
    fast = _outcome(path, fast=True, monkeypatch=monkeypatch)
    assert fast[0] == "ok" and fast[-1] == 500
    assert fast == _outcome(path, fast=False, monkeypatch=monkeypatch)


def test_a_header_longer_than_the_first_read_is_read_on(tmp_path, monkeypatch):
    # sources so long that the header passes the first 8 KiB read
    decls = [StreamDecl(0, "EVTS", "events", 64, 48, "cam" + "x" * 9000, 0, "LZ4")]
    raw = _small_file(tmp_path / "a.aedat4").read_bytes()
    n = struct.unpack_from("<i", raw, 14)[0]
    header = encode_header(1, -1, build_info(decls))  # -1: no data table
    table_at = decode_header(raw[18 : 18 + n])[1]
    data = raw[:14] + bytes(header) + raw[18 + n : table_at]
    path = tmp_path / "long.aedat4"
    path.write_bytes(data)
    assert len(header) > header_module._HEAD_BYTES
    fast = _outcome(path, fast=True, monkeypatch=monkeypatch)
    assert fast[0] == "ok" and fast[-1] == 500, fast
    assert fast == _outcome(path, fast=False, monkeypatch=monkeypatch)
    with open_recording(path) as r:  # through detection, whose first bytes hold the whole header
        assert r.info.metadata["camera"].startswith("camxxx")


def test_damaged_headers_give_what_the_checked_pass_gives(tmp_path, monkeypatch):
    """Every byte of the header flipped in a few ways, and the header cut short: both passes agree."""
    raw = _small_file(tmp_path / "a.aedat4").read_bytes()
    n = struct.unpack_from("<i", raw, 14)[0]
    rng = np.random.default_rng(7)
    positions = sorted(set(range(0, 18 + 160)) | set(rng.integers(18, 18 + n, 200).tolist()))
    path = tmp_path / "bad.aedat4"
    taken = declined = 0
    for pos in positions:
        for flip in (0x01, 0x80, 0xFF):
            data = bytearray(raw)
            data[pos] ^= flip
            path.write_bytes(bytes(data))
            fast = _outcome(path, fast=True, monkeypatch=monkeypatch)
            assert fast == _outcome(path, fast=False, monkeypatch=monkeypatch), (pos, flip)
            if _took_fast(bytes(data)):
                taken += 1
            else:
                declined += 1
    for cut in (0, 5, 14, 17, 18, 40, 18 + n // 2, 18 + n - 1):
        path.write_bytes(raw[:cut])
        assert _outcome(path, fast=True, monkeypatch=monkeypatch) == _outcome(path, fast=False, monkeypatch=monkeypatch)
    # both ways were exercised: flips the compiled pass took, and flips it left to the checked one
    assert taken > 100 and declined > 100


def _header_fields(raw: bytes) -> list[tuple[int, int, str]]:
    """``(file position, size, what)`` of every offset and length in the IOHeader (a clean file's layout)."""
    base = 18
    pos = base + struct.unpack_from("<I", raw, base)[0]
    vt = pos - struct.unpack_from("<i", raw, pos)[0]
    vlen = struct.unpack_from("<H", raw, vt)[0]
    out = [(14, 4, "header length"), (base, 4, "root offset"), (pos, 4, "vtable offset"),
           (vt, 2, "vtable length"), (vt + 2, 2, "table length")]
    offs = [struct.unpack_from("<H", raw, vt + 4 + 2 * i)[0] for i in range((vlen - 4) // 2)]
    out += [(vt + 4 + 2 * i, 2, f"field {i} offset") for i in range(len(offs))]
    p = pos + offs[2]
    s = p + struct.unpack_from("<I", raw, p)[0]
    out += [(p, 4, "infoNode offset"), (s, 4, "infoNode length"), (pos + offs[1], 8, "data table position")]
    return out


def test_every_offset_and_length_at_its_limits_gives_what_the_checked_pass_gives(tmp_path, monkeypatch):
    """Each offset or length of the header set to the values around every limit the checked decoder has."""
    raw = _small_file(tmp_path / "a.aedat4").read_bytes()
    end = 18 + struct.unpack_from("<i", raw, 14)[0]
    path = tmp_path / "edge.aedat4"
    seen = set()
    for at, size, what in _header_fields(raw):
        old = int.from_bytes(raw[at : at + size], "little", signed=size == 8)
        values = set(range(0, 10)) | {old - 1, old + 1, (1 << (8 * size - 1)) - 1, -1}
        # targets landing around the end of the header, for values that point or count forward
        values |= {end - at + d for d in range(-10, 6)} | {end - (at + 4) - old + d for d in range(-6, 6)}
        for v in sorted(values):
            data = bytearray(raw)
            data[at : at + size] = (v % (1 << (8 * size))).to_bytes(size, "little")
            path.write_bytes(bytes(data))
            fast = _outcome(path, fast=True, monkeypatch=monkeypatch)
            assert fast == _outcome(path, fast=False, monkeypatch=monkeypatch), (what, v)
            seen.add((what, fast[0]))
    # every field was accepted with some values and refused with others
    assert {w for w, o in seen if o == "ok"} >= {"infoNode length", "field 0 offset"}
    assert {w for w, o in seen if o == "error"} >= {"root offset", "infoNode length", "vtable length", "table length"}
