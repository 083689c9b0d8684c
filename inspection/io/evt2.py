"""Prophesee RAW EVT 2.0 reader.

EVT 2.0 is a stream of little-endian 32-bit words; the top 4 bits give the
word type (Prophesee, "EVT 2.0 Format"):

====  =============  =======================================================
type  name           payload
====  =============  =======================================================
0x0   CD_OFF         time low (bits 22-27), x (bits 11-21), y (bits 0-10)
0x1   CD_ON          same, polarity ON
0x8   EVT_TIME_HIGH  bits 6-33 of the timestamp (bits 0-27)
0xA   EXT_TRIGGER    time low (22-27), channel id (8-12), edge (bit 0)
0xE   OTHERS         vendor extensions (skipped)
0xF   CONTINUED      extra data of multi-word events (skipped)
====  =============  =======================================================

An event's timestamp is ``TIME_HIGH * 64 + time low`` µs. The 34-bit time
wraps every 4.77 h: a TIME_HIGH that steps back by half its range or more
counts one wrap. Events are stamped exactly as encoded, without clamping, and
words before the first TIME_HIGH (no time base yet) are skipped, as OpenEB
does. Other types are reserved; they are counted in
``reader.stats["ignored_words"]``.
"""

from __future__ import annotations

import numba
import numpy as np

from ._prophesee_raw import S_IGNORED, S_SKIPPED, PropheseeRawReader
from .base import register_reader

_TH = 0  # TIME_HIGH field << 6 as last read (-1 before the first)
_WRAP = 1  # wraps * 2**34, in µs

_HIGH_RANGE = np.int64(1) << 34


@numba.njit(cache=True, nogil=True)
def decode_evt2(words, start, state, t_out, x_out, y_out, p_out, trig_t, trig_kind):
    """Decode EVT 2.0 ``words[start:]`` into the output columns, carrying ``state``.

    Returns ``(n_events, n_triggers, next_word)``; stops early when the event
    or trigger columns are full.
    """
    n_words = words.shape[0]
    cap = t_out.shape[0]
    tcap = trig_t.shape[0]
    th = state[_TH]
    wrap = state[_WRAP]
    ignored = state[S_IGNORED]
    i = start
    if th < 0:
        while i < n_words and (words[i] >> 28) != 8:
            i += 1
        state[S_SKIPPED] += i - start
        if i < n_words:
            th = np.int64(words[i] & 0x0FFFFFFF) << 6
            i += 1
    base = th + wrap
    n = 0
    nt = 0
    while i < n_words:
        # Each word yields at most one event or trigger: decode a run of words
        # that cannot overflow the columns without checking per word.
        room = min(cap - n, tcap - nt, n_words - i)
        if room <= 0:
            break
        stop = i + room
        # Unsigned indices spare numba its negative-index wraparound code in the hot loop.
        for j in range(i, stop):
            w = np.int64(words[np.uint64(j)])
            ty = w >> 28
            if ty <= 1:  # CD_OFF / CD_ON
                u = np.uint64(n)
                t_out[u] = base + ((w >> 22) & 0x3F)
                x_out[u] = (w >> 11) & 0x7FF
                y_out[u] = w & 0x7FF
                p_out[u] = 2 * ty - 1
                n += 1
            elif ty == 8:  # EVT_TIME_HIGH
                h = (w & 0x0FFFFFFF) << 6
                if th - h >= (_HIGH_RANGE >> 1):
                    wrap += _HIGH_RANGE
                th = h
                base = th + wrap
            elif ty == 0xA:  # EXT_TRIGGER
                u = np.uint64(nt)
                trig_t[u] = base + ((w >> 22) & 0x3F)
                trig_kind[u] = ((w >> 8) & 0x1F) * 2 + (w & 1)
                nt += 1
            elif ty != 0xE and ty != 0xF:
                ignored += 1
        i = stop
    state[_TH] = th
    state[_WRAP] = wrap
    state[S_IGNORED] = ignored
    return n, nt, i


#: Bits of an EVT 2.0 seek token that hold the word index; the wrap count sits above them.
_WORD_BITS = 40


@numba.njit(cache=True, nogil=True)
def evt2_resume_point(words, start, before):
    """The first TIME_HIGH word at or after ``start``: ``(index, time, token bits above the word)`` or ``(-1, 0, 0)``.

    Decoding from a TIME_HIGH word needs only the wrap count: every event after it is
    ``TIME_HIGH * 64 + time low`` plus the wraps. ``before`` is the decoder state at ``start``.
    """
    th = before[_TH]
    wrap = before[_WRAP]
    for i in range(start, words.shape[0]):
        w = np.int64(words[i])
        if (w >> 28) == 8:
            h = (w & 0x0FFFFFFF) << 6
            if th >= 0 and th - h >= (_HIGH_RANGE >> 1):
                wrap += _HIGH_RANGE
            return i, h + wrap, wrap // _HIGH_RANGE
    return -1, 0, 0


@register_reader
class Evt2Reader(PropheseeRawReader):
    """Prophesee RAW files in EVT 2.0 encoding (Gen3/Gen4/IMX636 cameras)."""

    format = "evt2"
    description = "Prophesee RAW EVT 2.0 (32-bit words; events, triggers)"
    evt_version = "2.0"
    word_dtype = np.dtype("<u4")
    kernel = staticmethod(decode_evt2)
    resume_kernel = staticmethod(evt2_resume_point)
    token_word_bits = _WORD_BITS

    @staticmethod
    def _resume_state(high: int, state: np.ndarray) -> None:
        state[_WRAP] = int(high) * _HIGH_RANGE


# encoder (spec-conformant words; the tests' round trips and `evsort simulate` use it) ----------
@numba.njit(cache=True, nogil=True)
def encode_evt2(t, x, y, p, trig_t, trig_kind, state, out):
    """Encode events (sorted by t) and triggers into EVT 2.0 words; ``state`` = [time high written]."""
    n = t.shape[0]
    nt = trig_t.shape[0]
    cur_h = state[0]
    step = (np.int64(1) << 27) - 1
    k = 0
    i = 0
    j = 0
    while i < n or j < nt:
        take_trig = j < nt and (i >= n or trig_t[j] <= t[i])
        tt = trig_t[j] if take_trig else t[i]
        h = tt >> 6
        if k + 4 + (h - cur_h) // step > out.shape[0]:
            raise ValueError("encode_evt2: output too small (see evt2_words_bound)")
        if h != cur_h:
            if cur_h >= 0:
                while h - cur_h > step:
                    cur_h += step
                    out[k] = (np.int64(8) << 28) | (cur_h & 0x0FFFFFFF)
                    k += 1
            out[k] = (np.int64(8) << 28) | (h & 0x0FFFFFFF)
            k += 1
            cur_h = h
        lo = tt & 0x3F
        if take_trig:
            kind = trig_kind[j]
            out[k] = (np.int64(0xA) << 28) | (lo << 22) | (((kind >> 1) & 0x1F) << 8) | (kind & 1)
            j += 1
        else:
            ty = 1 if p[i] > 0 else 0
            out[k] = (np.int64(ty) << 28) | (lo << 22) | ((np.int64(x[i]) & 0x7FF) << 11) | (np.int64(y[i]) & 0x7FF)
            i += 1
        k += 1
    state[0] = cur_h
    return k



def evt2_words_bound(n_events: int, n_triggers: int, span_us: int) -> int:
    """Words :func:`encode_evt2` may write (two per event or trigger, plus gap TIME_HIGHs)."""
    return 2 * (n_events + n_triggers) + (max(0, span_us) >> 33) + 64
