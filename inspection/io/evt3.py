"""Prophesee RAW EVT 3.0 reader.

EVT 3.0 is a stream of little-endian 16-bit words; the top 4 bits give the
word type, the other 12 its payload (Prophesee, "EVT 3.0 Format"):

====  ============  =====================================================
type  name          payload
====  ============  =====================================================
0x0   ADDR_Y        y (bits 0-10), system type master/slave (bit 11)
0x2   ADDR_X        x (bits 0-10), polarity (bit 11): one CD event
0x3   VECT_BASE_X   base x (bits 0-10), polarity (bit 11) for vectors
0x4   VECT_12       12-bit validity mask: events at base x + i; base x += 12
0x5   VECT_8        8-bit validity mask: events at base x + i; base x += 8
0x6   TIME_LOW      low 12 bits of the 24-bit time base
0x7   CONTINUED_4   extra data of the previous word (skipped)
0x8   TIME_HIGH     high 12 bits of the 24-bit time base
0xA   EXT_TRIGGER   edge (bit 0), channel id (bits 8-11)
0xE   OTHERS        system events, followed by CONTINUED words (skipped)
0xF   CONTINUED_12  extra data of the previous word (skipped)
====  ============  =====================================================

Timestamps are ``loops * 2**24 + TIME_HIGH * 4096 + TIME_LOW`` µs. The 24-bit
base wraps every 16.777216 s: a TIME_HIGH that steps back by half the range
or more counts one loop (the rule of OpenEB's decoder). A new TIME_HIGH value
resets TIME_LOW to 0 until the next TIME_LOW word (OpenEB does the same);
events are stamped with the time base current when their word arrives, with
no clamping. Words before the first TIME_HIGH have no time base and are
skipped, as OpenEB does. Type 0x1 is the row address of non-CD (exposure
measurement) events; the events that follow it are not CD events and are
dropped (counted in ``reader.stats["non_cd_events"]``).

See ``docs/formats.md`` for how this decoder compares with faery and
expelliarmus on real files.
"""

from __future__ import annotations

import numba
import numpy as np

from ._prophesee_raw import S_IGNORED, S_NONCD, S_SKIPPED, PropheseeRawReader
from .base import register_reader

# Kernel state slots of this encoding (shared bookkeeping slots are in _prophesee_raw).
_TH = 0  # current TIME_HIGH (-1 before the first)
_TL = 1  # current TIME_LOW
_LOOP = 2  # loops * 2**24, in µs
_Y = 3  # current row
_BX = 4  # vector base x
_VP = 5  # vector polarity (0/1)
_CD = 6  # 1 while the current row address is a CD one


@numba.njit(cache=True, nogil=True)
def decode_evt3(words, start, state, t_out, x_out, y_out, p_out, trig_t, trig_kind):
    """Decode EVT 3.0 ``words[start:]`` into the output columns, carrying ``state``.

    Returns ``(n_events, n_triggers, next_word)``; decoding stops early when
    the columns could overflow (fewer than 12 event slots or no trigger slot left).
    """
    n_words = words.shape[0]
    cap = t_out.shape[0]
    tcap = trig_t.shape[0]
    th = state[_TH]
    tl = state[_TL]
    loop = state[_LOOP]
    y = state[_Y]
    bx = state[_BX]
    vp = state[_VP]
    is_cd = state[_CD]
    ignored = state[S_IGNORED]
    noncd = state[S_NONCD]
    i = start
    if th < 0:
        # No time base yet: skip to the first TIME_HIGH.
        while i < n_words and (words[i] >> 12) != 8:
            i += 1
        state[S_SKIPPED] += i - start
        if i < n_words:
            th = np.int64(words[i] & 0xFFF)
            tl = 0
            i += 1
    t = loop + (th << 12) + tl
    n = 0
    nt = 0
    while i < n_words:
        # A word yields at most 12 events or one trigger: decode a run of words
        # that cannot overflow the columns without checking per word.
        room = min((cap - n) // 12, tcap - nt, n_words - i)
        if room <= 0:
            break
        stop = i + room
        # Unsigned indices spare numba its negative-index wraparound code in the hot loop.
        for j in range(i, stop):
            w = np.int64(words[np.uint64(j)])
            ty = w >> 12
            # A two-level dispatch (address words first, then the rest) mispredicts
            # less than one long if-chain: about 15 % faster on real recordings.
            if ty < 4:
                if ty == 2:  # ADDR_X
                    if is_cd:
                        u = np.uint64(n)
                        t_out[u] = t
                        x_out[u] = w & 0x7FF
                        y_out[u] = y
                        p_out[u] = ((w >> 10) & 2) - 1
                        n += 1
                    else:
                        noncd += 1
                elif ty == 0:  # ADDR_Y (CD)
                    y = w & 0x7FF
                    is_cd = 1
                elif ty == 3:  # VECT_BASE_X
                    bx = w & 0x7FF
                    vp = (w >> 11) & 1
                else:  # 0x1: row address of non-CD (EM) events
                    y = w & 0x7FF
                    is_cd = 0
            elif ty == 6:  # TIME_LOW
                tl = w & 0xFFF
                t = loop + (th << 12) + tl
            elif ty == 8:  # TIME_HIGH
                h = w & 0xFFF
                if h != th:
                    if th - h >= 2048:
                        loop += 1 << 24
                    th = h
                    tl = 0
                    t = loop + (th << 12)
            elif ty <= 5:  # VECT_12 / VECT_8
                nbits = 12 if ty == 4 else 8
                mask = w & ((1 << nbits) - 1)
                if is_cd:
                    pol = 2 * vp - 1
                    # Write every slot, keep the set bits: no branch to mispredict per bit.
                    for k in range(nbits):
                        u = np.uint64(n)
                        t_out[u] = t
                        x_out[u] = bx + k
                        y_out[u] = y
                        p_out[u] = pol
                        n += (mask >> k) & 1
                else:
                    while mask:
                        noncd += mask & 1
                        mask >>= 1
                # Vectors without a new VECT_BASE_X keep advancing; stop below the
                # uint16 limit so a runaway base cannot wrap back inside the sensor.
                bx = min(bx + nbits, 0xFFF0)
            elif ty == 0xA:  # EXT_TRIGGER
                u = np.uint64(nt)
                trig_t[u] = t
                trig_kind[u] = ((w >> 8) & 0xF) * 2 + (w & 1)
                nt += 1
            elif ty == 9 or ty == 0xB or ty == 0xC:
                ignored += 1
            # 0x7 CONTINUED_4, 0xD IMU, 0xE OTHERS, 0xF CONTINUED_12: nothing for CD decoding
        i = stop
    state[_TH] = th
    state[_TL] = tl
    state[_LOOP] = loop
    state[_Y] = y
    state[_BX] = bx
    state[_VP] = vp
    state[_CD] = is_cd
    state[S_IGNORED] = ignored
    state[S_NONCD] = noncd
    return n, nt, i


#: Bits of an EVT 3.0 seek token that hold the word index (2**36 words: 128 GiB).
_WORD_BITS = 36
#: Bits of the loop count (2**15 loops of 16.8 s: 6 days).
_LOOP_BITS = 15


@numba.njit(cache=True, nogil=True)
def evt3_resume_point(words, start, before):
    """A word at or after ``start`` where decoding can begin anew: ``(index, time, token bits above the word)``.

    It is a TIME_HIGH word that changes the time high (so TIME_LOW restarts at 0) and after
    which a VECT_BASE_X comes before any vector word (so the vector base and polarity do
    not matter). Decoding from there needs the loop count and the current row (``y`` and
    whether it is a CD row), which go into the token: loops (15 bits), y (11), CD (1).
    ``(-1, 0, 0)`` when this call's words hold no such word (or its vectors are undetermined).
    """
    n = words.shape[0]
    th = before[_TH]
    loop = before[_LOOP]
    y = before[_Y]
    cd = before[_CD]
    for i in range(start, n):
        w = np.int64(words[i])
        ty = w >> 12
        if ty <= 1:
            if th >= 0:  # before the first time base the decoder skips row words too
                y = w & 0x7FF
                cd = 1 - ty
        elif ty == 8:
            h = w & 0xFFF
            if th >= 0 and h == th:
                continue  # a repeated TIME_HIGH keeps TIME_LOW: not a fresh start
            if th >= 0 and th - h >= 2048:
                loop += 1 << 24
            th = h
            based = False
            for j in range(i + 1, n):
                tj = np.int64(words[j]) >> 12
                if tj == 3:
                    based = True
                    break
                if tj == 4 or tj == 5:
                    return -1, 0, 0  # a vector continuing the previous base
            if not based:
                return -1, 0, 0  # the call's words end first: undetermined, the next call tries again
            loops = loop >> 24
            if loops >= (1 << _LOOP_BITS):
                return -1, 0, 0
            return i, loop + (h << 12), loops | (y << _LOOP_BITS) | (cd << (_LOOP_BITS + 11))
    return -1, 0, 0


@register_reader
class Evt3Reader(PropheseeRawReader):
    """Prophesee RAW files in EVT 3.0 encoding (Gen4/IMX636/GenX320 cameras)."""

    format = "evt3"
    description = "Prophesee RAW EVT 3.0 (16-bit vectorised words; events, triggers)"
    evt_version = "3.0"
    word_dtype = np.dtype("<u2")
    kernel = staticmethod(decode_evt3)
    resume_kernel = staticmethod(evt3_resume_point)
    token_word_bits = _WORD_BITS

    @staticmethod
    def _resume_state(high: int, state: np.ndarray) -> None:
        state[_LOOP] = (int(high) & ((1 << _LOOP_BITS) - 1)) << 24
        state[_Y] = (int(high) >> _LOOP_BITS) & 0x7FF
        state[_CD] = (int(high) >> (_LOOP_BITS + 11)) & 1


# encoder (spec-conformant words; the tests' round trips and `evsort simulate` use it) ----------
@numba.njit(cache=True, nogil=True)
def encode_evt3(t, x, y, p, trig_t, trig_kind, state, out):
    """Encode events (sorted by t) and triggers into EVT 3.0 words.

    ``state`` = [full time-high written (-1 none), time-low written, row written];
    ``out`` needs room for ``6 * len(t) + 4 * len(trig_t) + 8`` words plus one
    TIME_HIGH word per 4096 us of time covered. Returns the number of words written.
    """
    n = t.shape[0]
    nt = trig_t.shape[0]
    cur_h = state[0]
    cur_l = state[1]
    cur_y = state[2]
    k = 0
    i = 0
    j = 0
    while i < n or j < nt:
        take_trig = j < nt and (i >= n or trig_t[j] <= t[i])
        tt = trig_t[j] if take_trig else t[i]
        h = tt >> 12
        lo = tt & 0xFFF
        if h != cur_h:
            if cur_h >= 0:
                if k + (h - cur_h) + 8 > out.shape[0]:
                    raise ValueError("encode_evt3: output too small (see evt3_words_bound)")
                # Every intermediate TIME_HIGH, as a sensor sends them (one per 4096 us):
                # decoders that only accept a wrap from 4095 to 0 (faery) keep the loop count.
                while h - cur_h > 1:
                    cur_h += 1
                    out[k] = 0x8000 | (cur_h & 0xFFF)
                    k += 1
            out[k] = 0x8000 | (h & 0xFFF)
            k += 1
            cur_h = h
            cur_l = 0
        if k + 8 > out.shape[0]:
            raise ValueError("encode_evt3: output too small (see evt3_words_bound)")
        if lo != cur_l:
            out[k] = 0x6000 | lo
            k += 1
            cur_l = lo
        if take_trig:
            kind = trig_kind[j]
            out[k] = 0xA000 | (((kind >> 1) & 0xF) << 8) | (kind & 1)
            k += 1
            j += 1
            continue
        yy = y[i]
        if yy != cur_y:
            out[k] = yy & 0x7FF
            k += 1
            cur_y = yy
        pol = 1 if p[i] > 0 else 0
        # A run: same t, row and polarity, x increasing, within 20 columns of the first.
        e = i + 1
        while (
            e < n
            and e - i < 20
            and t[e] == tt
            and y[e] == yy
            and (p[e] > 0) == (pol == 1)
            and x[e] > x[e - 1]
            and x[e] - x[i] < 20
        ):
            e += 1
        if e - i >= 2:
            x0 = np.int64(x[i])
            m12 = 0
            m8 = 0
            for q in range(i, e):
                d = np.int64(x[q]) - x0
                if d < 12:
                    m12 |= 1 << d
                else:
                    m8 |= 1 << (d - 12)
            out[k] = 0x3000 | (pol << 11) | (x0 & 0x7FF)
            out[k + 1] = 0x4000 | m12
            k += 2
            if m8:
                out[k] = 0x5000 | m8
                k += 1
            i = e
        else:
            out[k] = 0x2000 | (pol << 11) | (np.int64(x[i]) & 0x7FF)
            k += 1
            i += 1
    state[0] = cur_h
    state[1] = cur_l
    state[2] = cur_y
    return k



def evt3_words_bound(n_events: int, n_triggers: int, span_us: int) -> int:
    """Words :func:`encode_evt3` may write for that many events/triggers over ``span_us`` µs
    (counted from the last time the encoder state holds)."""
    return 6 * n_events + 4 * n_triggers + (max(0, span_us) >> 12) + 64
