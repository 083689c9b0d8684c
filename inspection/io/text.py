"""UZH/RPG event text files: one event per line, ``t x y p``.

The Event-Camera Dataset (Mueggler et al. 2017) and tools built on it store
``events.txt`` as lines ``t x y p`` — ``t`` in seconds (a decimal, often with
nanosecond digits), ``x``/``y`` pixel column/row (row 0 at the top), ``p`` 0/1
(1 = ON; ``-1`` is read as OFF too). Blank lines and lines starting with ``#`` are
skipped; fields are separated by spaces, tabs or commas. A first line of column
names (``t,x,y,p``, ``timestamp x y polarity``, ...) is skipped when its order is
t x y p, and refused otherwise.

Time is converted to integer microseconds from the decimal digits themselves
(exponent notation included), rounding half up on the seventh decimal, so
``43.499039001`` becomes ``43499039`` µs and ``49.006624999`` becomes
``49006625`` µs with no floating-point error.

The format carries no sensor size. Pass ``width``/``height``, else the reader
takes the largest ``x``/``y`` in the file plus one (a fast first pass over the
file; the RPG DAVIS240C samples give 240×180 this way).

Parsing is a numba kernel over blocks of bytes cut at line ends: a strict fast
path takes the common ``digits.digits x y p`` line, and any other line goes
through a careful parser (signs, exponents, comments, float-looking integer
fields). A malformed line raises :class:`FormatError` with its 1-based line number.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Iterator

import numba
import numpy as np

from ..events import Events, RecordingChunk
from .base import MAX_CHUNK_EVENTS, Reader, StreamInfo, register_reader
from .seek_points import row_points

#: Bytes parsed per block at most (lines are never split between blocks); a reader
#: asked for small chunks reads smaller blocks: _BYTES_PER_LINE per event, at least _MIN_BLOCK_BYTES.
BLOCK_BYTES = 1 << 24
_MIN_BLOCK_BYTES = 1 << 16
_BYTES_PER_LINE = 16  # a short line: the block never holds far more lines than a chunk

_ERR_FIELDS, _ERR_NUMBER, _ERR_RANGE = 1, 2, 3
_ERRORS = {
    _ERR_FIELDS: "expected 4 fields 't x y p'",
    _ERR_NUMBER: "not a number",
    _ERR_RANGE: "value out of range (x, y must be 0..65535, p 0/1/-1, t >= 0)",
}


@numba.njit(cache=True, nogil=True)
def _is_space(c):
    return c == 32 or c == 9 or c == 13 or c == 44  # space, tab, CR, comma


@numba.njit(cache=True, nogil=True)
def _parse_int(buf, i, end):
    """(value, next index, ok) of an optionally signed decimal integer at ``buf[i]``."""
    neg = False
    if i < end and (buf[i] == 45 or buf[i] == 43):
        neg = buf[i] == 45
        i += 1
    v = np.int64(0)
    start = i
    while i < end and 48 <= buf[i] <= 57:
        v = v * 10 + (buf[i] - 48)
        i += 1
        if v > (1 << 40):
            return v, i, False
    if i == start:
        return v, i, False
    return (-v if neg else v), i, True


@numba.njit(cache=True, nogil=True)
def _parse_time_us(buf, i, end, scale_digits):
    """Decimal text (optionally with an exponent) × 10**scale_digits, rounded half up, exactly.

    Digits accumulate into an integer mantissa (up to 18 significant digits), so
    no binary floating point is involved. Returns (value, next index, ok).
    """
    neg = False
    if i < end and (buf[i] == 45 or buf[i] == 43):
        neg = buf[i] == 45
        i += 1
    mant = np.int64(0)
    sig = 0  # significant digits held in mant
    power = 0  # decimal exponent of mant's last digit
    nd = 0
    while i < end and 48 <= buf[i] <= 57:
        if sig < 18:
            mant = mant * 10 + (buf[i] - 48)
            if mant:
                sig += 1
        else:
            power += 1
        nd += 1
        i += 1
    if i < end and buf[i] == 46:
        i += 1
        while i < end and 48 <= buf[i] <= 57:
            if sig < 18:
                mant = mant * 10 + (buf[i] - 48)
                power -= 1
                if mant:
                    sig += 1
            nd += 1
            i += 1
    if nd == 0:
        return np.int64(0), i, False
    if i < end and (buf[i] == 101 or buf[i] == 69):
        i += 1
        e, i, ok = _parse_int(buf, i, end)
        if not ok or e > 400 or e < -400:
            return np.int64(0), i, False
        power += e
    power += scale_digits
    val = mant
    if power >= 0:
        for _ in range(power):
            if val > (np.int64(1) << 59):
                return np.int64(0), i, False
            val *= 10
    elif power < -18:
        val = np.int64(0)
    else:
        div = np.int64(1)
        for _ in range(-power):
            div *= 10
        q = mant // div
        r = mant - q * div
        val = q + (1 if 2 * r >= div else 0)
    return (-val if neg else val), i, True


@numba.njit(cache=True, nogil=True)
def _parse_field(buf, s, j):
    """Separator then an integer field (``"1.0"``-style integral decimals accepted).

    Returns (value, next index, error code: 0, _ERR_FIELDS or _ERR_NUMBER).
    """
    if s >= j or not _is_space(buf[s]):
        return np.int64(0), s, 1
    while s < j and _is_space(buf[s]):
        s += 1
    if s >= j:
        return np.int64(0), s, 1
    v, s, ok = _parse_int(buf, s, j)
    if not ok and not (s < j and buf[s] == 46):
        return v, s, 2
    if s < j and buf[s] == 46:
        s += 1
        while s < j and buf[s] == 48:
            s += 1
        if s < j and not _is_space(buf[s]):
            return v, s, 2
    return v, s, 0


@numba.njit(cache=True, nogil=True)
def _fast_line(buf, i, n, scale_digits):
    """Strict fast path for the common line ``digits[.digits] x y p`` (p 0/1) ending in LF or CRLF.

    Returns (ok, t, x, y, p, index after the line). Anything else — signs,
    exponents, comments, blank lines, errors — returns ok False, and the
    careful per-line parser takes over for that line.
    """
    ip = np.int64(0)
    nd = 0
    while i < n and 48 <= buf[i] <= 57:
        ip = ip * 10 + (buf[i] - 48)
        i += 1
        nd += 1
    if nd == 0 or nd > 12:
        return False, 0, 0, 0, 0, i
    fr = np.int64(0)
    nf = 0
    ru = 0
    if i < n and buf[i] == 46:
        i += 1
        while i < n and 48 <= buf[i] <= 57:
            if nf < scale_digits:
                fr = fr * 10 + (buf[i] - 48)
            elif nf == scale_digits:
                ru = 1 if buf[i] >= 53 else 0
            nf += 1
            i += 1
    for _ in range(min(nf, scale_digits), scale_digits):
        fr *= 10
    val = ip
    for _ in range(scale_digits):
        val *= 10
    tv = val + fr + ru
    xv = np.int64(0)
    yv = np.int64(0)
    pv = np.int64(0)
    for f in range(3):
        if i >= n or not (buf[i] == 32 or buf[i] == 9 or buf[i] == 44):
            return False, 0, 0, 0, 0, i
        while i < n and (buf[i] == 32 or buf[i] == 9 or buf[i] == 44):
            i += 1
        v = np.int64(0)
        nd = 0
        while i < n and 48 <= buf[i] <= 57:
            v = v * 10 + (buf[i] - 48)
            i += 1
            nd += 1
        if nd == 0 or nd > 5:
            return False, 0, 0, 0, 0, i
        if f == 0:
            xv = v
        elif f == 1:
            yv = v
        else:
            pv = v
    if i < n and buf[i] == 13:
        i += 1
    if i < n and buf[i] != 10:
        return False, 0, 0, 0, 0, i
    if xv > 65535 or yv > 65535 or pv > 1:
        return False, 0, 0, 0, 0, i
    return True, tv, xv, yv, pv, min(i + 1, n)


@numba.njit(cache=True, nogil=True)
def _parse_block(buf, scale_digits, t, x, y, p, ln, bo, max_events):
    """Parse whole lines of ``buf`` into the columns (``ln``: line index, ``bo``: byte offset of the line).

    Returns (events, lines consumed, bytes consumed, error code, error line index
    within the block). Stops after ``max_events`` events at a line end.
    """
    n = buf.shape[0]
    i = 0
    k = 0
    line = 0
    while i < n:
        if k >= max_events:
            return k, line, i, 0, -1
        ok, tv, xv, yv, pv, nxt = _fast_line(buf, i, n, scale_digits)
        if ok:
            t[k] = tv
            x[k] = xv
            y[k] = yv
            p[k] = 1 if pv == 1 else -1
            ln[k] = line
            bo[k] = i
            k += 1
            i = nxt
            line += 1
            continue
        # careful path: find the line end
        j = i
        while j < n and buf[j] != 10:
            j += 1
        s = i
        while s < j and _is_space(buf[s]):
            s += 1
        if s == j or buf[s] == 35:  # blank or comment
            i = j + 1
            line += 1
            continue
        tv, s, ok = _parse_time_us(buf, s, j, scale_digits)
        if not ok:
            return k, line, i, 2, line
        xv, s, err = _parse_field(buf, s, j)
        if err:
            return k, line, i, err, line
        yv, s, err = _parse_field(buf, s, j)
        if err:
            return k, line, i, err, line
        pv, s, err = _parse_field(buf, s, j)
        if err:
            return k, line, i, err, line
        while s < j and _is_space(buf[s]):
            s += 1
        if s != j:
            return k, line, i, 1, line
        if tv < 0 or xv < 0 or xv > 65535 or yv < 0 or yv > 65535 or pv < -1 or pv > 1:
            return k, line, i, 3, line
        t[k] = tv
        x[k] = xv
        y[k] = yv
        p[k] = 1 if pv == 1 else -1
        ln[k] = line
        bo[k] = i
        k += 1
        i = j + 1
        line += 1
    return k, line, i, 0, -1


@register_reader
class RpgTextReader(Reader):
    """UZH/RPG ``events.txt``: ``t[s] x y p`` per line.

    Parameters
    ----------
    path : path-like
        The text file.
    repair : bool
        Drop events that break the event model instead of raising.
    width, height : int, optional
        Sensor size; by default the largest coordinate seen plus one.
    time_unit : {"s", "ms", "us"}
        Unit of the first column (seconds in the RPG format).
    chunk_events : int
        Events per yielded chunk.
    """

    format = "rpg-text"
    extensions = (".txt", ".csv")
    description = "UZH/RPG event text (t[s] x y p per line)"
    has_magic = False

    _DIGITS = {"s": 6, "ms": 3, "us": 0}

    def __init__(self, path, *, repair: bool = False, width: int | None = None, height: int | None = None,
                 time_unit: str = "s", chunk_events: int = MAX_CHUNK_EVENTS):
        super().__init__(path, repair=repair)
        if time_unit not in self._DIGITS:
            raise self.error(f"unknown time unit {time_unit!r}; use s, ms or us")
        self.scale_digits = self._DIGITS[time_unit]
        self.chunk_events = max(1, int(chunk_events))
        self._skip_bytes, self._skip_lines = self._header()
        size_from = "given"
        count = None
        if width is None or height is None:
            mx, my, count = self._scan()
            width = mx + 1 if width is None else width
            height = my + 1 if height is None else height
            size_from = "largest x/y in the file + 1"
        meta = {"time_unit": time_unit, "sensor_size_from": size_from}
        self.info = StreamInfo(
            str(self.path), self.format, int(width), int(height), ["events"], meta, event_count=count
        )

    @classmethod
    def sniff(cls, head: bytes, path: Path) -> bool:
        return False

    _ALIASES = {"t": "t", "ts": "t", "time": "t", "timestamp": "t", "timestamps": "t",
                "x": "x", "y": "y", "p": "p", "pol": "p", "polarity": "p", "polarities": "p"}

    def _header(self) -> tuple[int, int]:
        """(bytes, lines) to skip for a column-name line such as ``t,x,y,p`` before the first event."""
        with open(self.path, "rb") as f:
            head = f.read(1 << 16)
        pos = 0
        for number, raw in enumerate(head.split(b"\n"), start=1):
            end = pos + len(raw) + 1
            line = raw.strip()
            if not line or line.startswith(b"#"):
                pos = end
                continue
            if re.search(rb"[^\x09\x0d\x20-\x7e]", line):
                return 0, 0  # not text: the parser reports the line
            if not re.search(rb"[A-Za-z_]", line) or re.match(rb"^[-+]?[0-9.]+([eE][-+]?[0-9]+)?[\s,]", line):
                return 0, 0  # the first line is data (or garbage the parser reports)
            names = [re.sub(r"[\[(].*$", "", n).lower() for n in re.split(r"[\s,;]+", line.decode("latin-1")) if n]
            cols = [self._ALIASES.get(n) for n in names]
            if cols != ["t", "x", "y", "p"]:
                raise self.error(f"column names {' '.join(names)!r}: only the order t x y p is read", line=number)
            return end, number
        return 0, 0

    def _blocks(self, start: int = 0) -> Iterator[tuple[np.ndarray, int]]:
        """(bytes of whole lines, byte offset) blocks of the file from byte ``start`` (a line start) on."""
        block = min(BLOCK_BYTES, max(_MIN_BLOCK_BYTES, _BYTES_PER_LINE * self.chunk_events))
        with open(self.path, "rb") as f:
            f.seek(start)
            offset = start
            rest = b""
            while True:
                data = f.read(block)
                if not data:
                    if rest:
                        yield np.frombuffer(rest, np.uint8), offset
                    return
                data = rest + data
                cut = data.rfind(b"\n") + 1
                if cut == 0:
                    if len(data) > block:
                        raise self.error(f"no line end in {len(data)} bytes: not a text event file", offset=offset)
                    rest = data
                    continue
                yield np.frombuffer(data, np.uint8, cut), offset
                offset += cut
                rest = data[cut:]

    def _parse(self, w: int = 65536, h: int = 65536, start: int = 0) -> Iterator[tuple[Events, np.ndarray, np.ndarray]]:
        """(events, 1-based line number, byte offset of each event's line) of each parsed piece.

        From a seek point (``start`` > 0) line numbers are not known: they count from 1 at
        ``start``, and errors name the byte offset instead.
        """
        line0 = 1
        cap = self.chunk_events
        skip = self._skip_bytes if start == 0 else 0
        for buf, off in self._blocks(start):
            pos = 0
            if skip and off == 0:
                if skip > buf.shape[0]:
                    raise self.error("column-name line longer than a block", line=self._skip_lines)
                pos = skip
                line0 = self._skip_lines + 1
            while pos < buf.shape[0]:
                t = np.empty(cap, np.int64)
                x = np.empty(cap, np.uint16)
                y = np.empty(cap, np.uint16)
                p = np.empty(cap, np.int8)
                ln = np.empty(cap, np.int64)
                bo = np.empty(cap, np.int64)
                k, lines, used, err, err_line = _parse_block(buf[pos:], self.scale_digits, t, x, y, p, ln, bo, cap)
                if err and start:
                    raise self.error(_ERRORS[err], offset=off + pos + used)
                if err:
                    raise self.error(_ERRORS[err], line=line0 + err_line)
                yield Events(t[:k], x[:k], y[:k], p[:k], w, h), ln[:k] + line0, bo[:k] + (off + pos)
                line0 += lines
                pos += used
                if used == 0:
                    break

    def _scan(self) -> tuple[int, int, int]:
        mx = my = -1
        n = 0
        for ev, _, _ in self._parse():
            if len(ev):
                mx = max(mx, int(ev.x.max()))
                my = max(my, int(ev.y.max()))
                n += len(ev)
        return max(mx, 0), max(my, 0), n

    # seeking: a token is the byte offset of a line start ---------------------------------
    def resume_at(self, token: int) -> None:
        size = self.file_stat.st_size
        if not self._skip_bytes <= int(token) < max(size, 1):
            raise self.error(f"seek point at byte {int(token)} lies outside the {size}-byte file")
        self._start_byte = int(token)

    def _chunks(self) -> Iterator[RecordingChunk]:
        start = getattr(self, "_start_byte", 0)
        t_before = None
        for ev, lines, offsets in self._parse(self.width, self.height, start):
            if len(ev):
                pts_t, pts_k = row_points(ev.t, t_before)
                extra = {"resume_points": (pts_t, offsets[pts_k])}
                extra.update({"offsets": offsets} if start else {"line": int(lines[0]), "lines": lines})
                t_before = int(ev.t[-1])
                yield RecordingChunk(ev, extra=extra)

    def _raise_at(self, chunk: RecordingChunk, reason: str, index: int):
        # blank and comment lines make "first line + index" wrong: use each event's own line
        lines = chunk.extra.get("lines")
        if lines is not None:
            chunk.extra["line"] = int(lines[index]) - index
        offsets = chunk.extra.get("offsets")
        if offsets is not None:  # resumed at a seek point: line numbers are not known, byte offsets are
            ev = chunk.events
            raise self.error(f"{reason} (t={int(ev.t[index])} us, x={int(ev.x[index])}, y={int(ev.y[index])}, "
                             f"sensor {ev.width}x{ev.height}); use --repair to drop such events",
                             offset=int(offsets[index]))
        super()._raise_at(chunk, reason, index)
