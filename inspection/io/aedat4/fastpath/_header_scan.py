"""The start of an AEDAT 4.0 file — magic, header length, IOHeader flatbuffer and
its infoNode — checked and scanned in one compiled pass.

This is the fast path of opening a file: a clean header as DV and evsort write
it costs one kernel call instead of a Python flatbuffer walk and a second call
for the XML (~10 µs of a ~200 µs read of a small recording). It only ever
*accepts*: anything it does not take — a header longer than the bytes given, any
offset or length the checked decoder (:func:`._schema.decode_header`) would
reject, an infoNode outside the scanner's subset (:mod:`._info_scan`) — answers
:data:`DECLINED`, and the reader then goes the checked way, which gives the
exact error or the ``xml.etree`` parse. So both ways agree on every file they
both take; ``tests/inspection/io/test_aedat4_header_scan.py`` holds them to it.
"""

from __future__ import annotations

import numba
import numpy as np

from ....numba_cache import drop_stale_cache
from . import _info_scan
from ._info_scan import scan_info

MAGIC = b"#!AER-DAT4.0\r\n"
_MAGIC = np.frombuffer(MAGIC, np.uint8).copy()
_IOHE = np.frombuffer(b"IOHE", np.uint8).copy()
#: :func:`scan_header`'s answers besides a stream count
DECLINED = -1
MORE_BYTES = -2


@numba.njit(cache=True, nogil=True, inline="always")
def _u16(b, p):
    return np.int64(b[p]) | (np.int64(b[p + 1]) << 8)


@numba.njit(cache=True, nogil=True, inline="always")
def _u32(b, p):
    return _u16(b, p) | (_u16(b, p + 2) << 16)


@numba.njit(cache=True, nogil=True, inline="always")
def _i32(b, p):
    v = _u32(b, p)
    return v - (np.int64(1) << 32) if v >= np.int64(1) << 31 else v


@numba.njit(cache=True, nogil=True)
def scan_header(head, max_header, fields, out):
    """Scan the file's first bytes ``head`` (uint8).

    Returns the number of streams (rows of ``out``, spans relative to the
    infoNode) with ``fields`` = ``[header length, compression code, data table
    position, infoNode start, infoNode end]`` (positions in ``head``, trailing
    NULs left out); :data:`MORE_BYTES` with ``fields[0]`` = the header length
    when ``head`` ends inside a plausible header; :data:`DECLINED` otherwise.
    """
    m = _MAGIC.shape[0]
    if head.shape[0] < m + 4:
        return DECLINED
    for k in range(m):
        if head[k] != _MAGIC[k]:
            return DECLINED
    n = _i32(head, m)
    if n < 8 or n > max_header:
        return DECLINED
    fields[0] = n
    base = m + 4
    if base + n > head.shape[0]:
        return MORE_BYTES
    end = base + n
    for k in range(4):
        if head[base + 4 + k] != _IOHE[k]:
            return DECLINED
    # the root table and its vtable (the checks of _flatbuffers.Table)
    pos = base + _u32(head, base)
    if pos + 4 > end:
        return DECLINED
    vt = pos - _i32(head, pos)
    if vt < base or vt + 4 > end:
        return DECLINED
    vlen = _u16(head, vt)
    if vlen < 4 or vlen % 2 or vt + vlen > end or pos + _u16(head, vt + 2) > end:
        return DECLINED
    nf = (vlen - 4) // 2
    offs = np.zeros(3, np.int64)
    for i in range(nf):
        off = _u16(head, vt + 4 + 2 * i)
        if off and off < 4:
            return DECLINED
        if i < 3:
            offs[i] = off
    code = np.int64(0)  # compression: int32 field 0, default NONE
    if offs[0]:
        if pos + offs[0] + 4 > end:
            return DECLINED
        code = _i32(head, pos + offs[0])
    table = np.int64(-1)  # dataTablePosition: int64 field 1, default -1
    if offs[1]:
        p = pos + offs[1]
        if p + 8 > end:
            return DECLINED
        table = _u32(head, p) | (_i32(head, p + 4) << 32)
    if not offs[2]:  # no infoNode: the checked way says so
        return DECLINED
    p = pos + offs[2]
    if p + 4 > end:
        return DECLINED
    s = p + _u32(head, p)
    if s + 4 > end:
        return DECLINED
    length = _u32(head, s)
    a = s + 4
    b = a + length
    if b > end:
        return DECLINED
    while b > a and head[b - 1] == 0:
        b -= 1
    streams = scan_info(head[a:b], out)
    if streams < 0:
        return DECLINED
    fields[1] = code
    fields[2] = table
    fields[3] = a
    fields[4] = b
    return streams


# scan_header embeds scan_info (see drop_stale_cache)
drop_stale_cache([scan_header], [_info_scan.__file__])
