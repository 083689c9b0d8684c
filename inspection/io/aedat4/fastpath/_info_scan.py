"""A compiled scanner for the infoNode XML as DV writes it (the fast path of :func:`._info.parse_info`).

Parsing the ~3 kB stream description with ``xml.etree`` takes ~40 µs, a fifth of
reading a small recording. :func:`scan_info` accepts only a strict subset of
XML — the layout dv-processing and evsort write::

    <dv version="2.0">
        <node name="outInfo" path="...">
            <node name="0" path="..."> <attr key="compression" type="string">LZ4</attr> ...
                <node name="info" path="..."> <attr key="sizeX" type="int">346</attr> ...

ASCII only; no declaration, comments, entities (``&``), ``>`` or control bytes in
text and attribute values, attributes in exactly this order and spacing — and
answers "not mine" (-1) for anything else, including every malformed document;
:func:`._info.parse_info` then falls back to ``xml.etree``. So whatever it accepts
is well-formed XML whose parse it reproduces: for each stream node (a ``node``
child of the first ``node name="outInfo"`` child of ``dv``) the span of its name
and of the last value of each key in :data:`KEYS` among its own ``attr`` children
and those of its first ``node name="info"`` child.
"""

from __future__ import annotations

import numba
import numpy as np

from ....aedat4_plain import INFO_KEYS as KEYS
from ....aedat4_plain import INFO_STREAM_KEYS as STREAM_KEYS

#: Columns of a row of :func:`scan_info`'s output: name span, then a span per key (-1: absent).
COLUMNS = 2 + 2 * len(KEYS)
#: Streams and nesting depth the scanner handles (deeper or more: the fallback parser's job).
MAX_STREAMS = 64
MAX_DEPTH = 32
#: scan_info's answers besides a stream count
NOT_MINE = -1
NO_OUTINFO = -2


def _lit(s: str) -> np.ndarray:
    return np.frombuffer(s.encode(), np.uint8).copy()


_DV_OPEN = _lit("<dv")
_VERSION = _lit(' version="')
_DV_CLOSE = _lit("</dv")
_NODE_OPEN = _lit('<node name="')
_PATH = _lit(' path="')
_NODE_CLOSE = _lit("</node")
_ATTR_OPEN = _lit('<attr key="')
_TYPE = _lit(' type="')
_ATTR_CLOSE = _lit("</attr")
_OUTINFO = _lit("outInfo")
_INFO = _lit("info")
# the keys, one after another, and where each starts
_KEY_BYTES = _lit("".join(KEYS))
_KEY_AT = np.cumsum([0] + [len(k) for k in KEYS]).astype(np.int64)

# roles of the open nodes
_OTHER, _DV, _OUT, _STREAM, _INFO_NODE = 0, 1, 2, 3, 4


@numba.njit(cache=True, nogil=True)
def _at(buf, n, i, lit):
    """Whether ``buf[i:]`` starts with ``lit``."""
    m = lit.shape[0]
    if i + m > n:
        return False
    for k in range(m):
        if buf[i + k] != lit[k]:
            return False
    return True


@numba.njit(cache=True, nogil=True)
def _ws(buf, n, i):
    while i < n and (buf[i] == 32 or buf[i] == 10 or buf[i] == 9 or buf[i] == 13):
        i += 1
    return i


@numba.njit(cache=True, nogil=True)
def _value(buf, n, i):
    """End of an attribute value starting at ``i`` (at its closing quote), or -1 when it holds a byte not accepted."""
    while i < n:
        c = buf[i]
        if c == 34:  # "
            return i
        if c < 32 or c > 126 or c == 60 or c == 62 or c == 38:  # control, non-ASCII, < > &
            return -1
        i += 1
    return -1


@numba.njit(cache=True, nogil=True)
def _text(buf, n, i):
    """End of element text starting at ``i`` (at the next ``<``), or -1 when it holds a byte not accepted."""
    while i < n:
        c = buf[i]
        if c == 60:
            return i
        if (c < 32 and c != 9 and c != 10) or c > 126 or c == 62 or c == 38:
            return -1
        i += 1
    return -1


@numba.njit(cache=True, nogil=True)
def _same(buf, a, b, lit, la, lb):
    if b - a != lb - la:
        return False
    for k in range(b - a):
        if buf[a + k] != lit[la + k]:
            return False
    return True


@numba.njit(cache=True, nogil=True)
def _close_tag(buf, n, i, lit):
    """Position after ``lit`` + whitespace + ``>`` at ``i``, or -1."""
    if not _at(buf, n, i, lit):
        return -1
    i = _ws(buf, n, i + lit.shape[0])
    if i >= n or buf[i] != 62:
        return -1
    return i + 1


@numba.njit(cache=True, nogil=True)
def _tag_end(buf, n, i, optional):
    """Past an optional attribute ``optional="..."``, whitespace and ``>`` at ``i``, or -1."""
    if _at(buf, n, i, optional):
        i = _value(buf, n, i + optional.shape[0])
        if i < 0:
            return -1
        i += 1
    i = _ws(buf, n, i)
    if i >= n or buf[i] != 62:
        return -1
    return i + 1


@numba.njit(cache=True, nogil=True)
def scan_info(buf, out):
    """Scan the infoNode ``buf`` (uint8, NULs at the end removed) into ``out`` (``MAX_STREAMS × COLUMNS`` int64).

    Returns the number of streams, :data:`NO_OUTINFO`, or :data:`NOT_MINE` when
    ``buf`` is not in the accepted subset (then nothing can be concluded).
    """
    n = buf.shape[0]
    role = np.zeros(MAX_DEPTH + 1, np.int64)
    i = _ws(buf, n, 0)
    if not _at(buf, n, i, _DV_OPEN):
        return NOT_MINE
    i = _tag_end(buf, n, i + _DV_OPEN.shape[0], _VERSION)
    if i < 0:
        return NOT_MINE
    depth = 0
    role[0] = _DV
    found_out = False
    has_info = False
    streams = 0
    while True:
        i = _ws(buf, n, i)
        if i >= n:
            return NOT_MINE
        if _at(buf, n, i, _NODE_OPEN):
            a = i + _NODE_OPEN.shape[0]
            b = _value(buf, n, a)
            if b < 0:
                return NOT_MINE
            i = _tag_end(buf, n, b + 1, _PATH)
            if i < 0:
                return NOT_MINE
            if depth == MAX_DEPTH:
                return NOT_MINE
            parent = role[depth]
            depth += 1
            r = _OTHER
            if parent == _DV and not found_out and _same(buf, a, b, _OUTINFO, 0, _OUTINFO.shape[0]):
                r = _OUT
                found_out = True
            elif parent == _OUT:
                if streams == MAX_STREAMS:
                    return NOT_MINE
                out[streams, :] = -1
                out[streams, 0] = a
                out[streams, 1] = b
                streams += 1
                has_info = False
                r = _STREAM
            elif parent == _STREAM and not has_info and _same(buf, a, b, _INFO, 0, _INFO.shape[0]):
                r = _INFO_NODE
                has_info = True
            role[depth] = r
        elif _at(buf, n, i, _ATTR_OPEN):
            ka = i + _ATTR_OPEN.shape[0]
            kb = _value(buf, n, ka)
            if kb < 0 or not _at(buf, n, kb + 1, _TYPE):
                return NOT_MINE
            i = _value(buf, n, kb + 1 + _TYPE.shape[0])
            if i < 0:
                return NOT_MINE
            i = _ws(buf, n, i + 1)
            if i >= n or buf[i] != 62:
                return NOT_MINE
            ta = i + 1
            tb = _text(buf, n, ta)
            if tb < 0:
                return NOT_MINE
            i = _close_tag(buf, n, tb, _ATTR_CLOSE)
            if i < 0:
                return NOT_MINE
            r = role[depth]
            if r == _STREAM or r == _INFO_NODE:
                lo = 0 if r == _STREAM else STREAM_KEYS
                hi = STREAM_KEYS if r == _STREAM else len(KEYS)
                for k in range(lo, hi):
                    if _same(buf, ka, kb, _KEY_BYTES, _KEY_AT[k], _KEY_AT[k + 1]):
                        out[streams - 1, 2 + 2 * k] = ta
                        out[streams - 1, 3 + 2 * k] = tb
                        break
        elif _at(buf, n, i, _NODE_CLOSE):
            if depth == 0:
                return NOT_MINE
            i = _close_tag(buf, n, i, _NODE_CLOSE)
            if i < 0:
                return NOT_MINE
            depth -= 1
        elif depth == 0 and _at(buf, n, i, _DV_CLOSE):
            i = _close_tag(buf, n, i, _DV_CLOSE)
            if i < 0 or _ws(buf, n, i) != n:
                return NOT_MINE
            return streams if found_out else NO_OUTINFO
        else:
            return NOT_MINE
