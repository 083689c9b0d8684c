"""Benchmarks of the Prophesee RAW readers against faery and expelliarmus, and a RAW encoder.

:func:`bench_prophesee` times reading whole EVT 2.0 / EVT 3.0 files with
evsort, faery and expelliarmus in the same run (best of a few repeats, after
a warm-up so numba compilation is not timed; implementations take turns so
they share the machine's background load). The real sample files are short
(≤ 0.5 M events), so it also writes synthetic long files with
:func:`write_raw` and times those.

The encoder writes spec-conformant words: EVT 2.0 CD/TIME_HIGH/EXT_TRIGGER,
and EVT 3.0 TIME_HIGH/TIME_LOW/ADDR_Y/ADDR_X plus VECT_BASE_X + VECT_12 (+ VECT_8)
for runs of events that share time, row and polarity. It emits extra
TIME_HIGH words across gaps (EVT 3.0: every value, as sensors do) so decoders
keep the loop count. The tests use it for round trips.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Callable, Sequence

import numba
import numpy as np

from evsort.inspection.bench import BenchRow, best_of

#: events per synthetic long file
SYNTHETIC_EVENTS = 5_000_000


# encoders ------------------------------------------------------------------------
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
        while e < n and e - i < 20 and t[e] == tt and y[e] == yy and (p[e] > 0) == (pol == 1) and x[e] > x[e - 1] and x[e] - x[i] < 20:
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


def evt3_words_bound(n_events: int, n_triggers: int, span_us: int) -> int:
    """Words :func:`encode_evt3` may write for that many events/triggers over ``span_us`` µs
    (counted from the last time the encoder state holds)."""
    return 6 * n_events + 4 * n_triggers + (max(0, span_us) >> 12) + 64


def evt2_words_bound(n_events: int, n_triggers: int, span_us: int) -> int:
    """Words :func:`encode_evt2` may write (two per event or trigger, plus gap TIME_HIGHs)."""
    return 2 * (n_events + n_triggers) + (max(0, span_us) >> 33) + 64


def raw_header(encoding: str, width: int, height: int) -> bytes:
    """A RAW header naming the encoding and geometry the way Metavision 4+ writes it."""
    v = {"evt2": "2.0", "evt3": "3.0"}[encoding]
    return (
        f"% date 2026-01-01 00:00:00\n% evt {v}\n% format {encoding.upper()};height={height};width={width}\n"
        f"% geometry {width}x{height}\n% integrator_name evsort\n% plugin_name evsort_synthetic\n% end\n"
    ).encode("ascii")


def write_raw(
    path,
    encoding: str,
    t,
    x,
    y,
    p,
    width: int,
    height: int,
    *,
    trig_t=None,
    trig_kind=None,
    header: bytes | None = None,
    chunk: int = 1 << 20,
) -> int:
    """Write events (and triggers) as a RAW file; returns the number of words.

    ``encoding`` is ``"evt2"`` or ``"evt3"``. Events are encoded ``chunk`` at a
    time (bounded memory); triggers are merged into the first chunks by time.
    """
    enc, dtype = {"evt2": (encode_evt2, np.uint32), "evt3": (encode_evt3, np.uint16)}[encoding]
    t = np.ascontiguousarray(t, np.int64)
    x = np.ascontiguousarray(x, np.uint16)
    y = np.ascontiguousarray(y, np.uint16)
    p = np.ascontiguousarray(p, np.int8)
    trig_t = np.ascontiguousarray(np.empty(0) if trig_t is None else trig_t, np.int64)
    trig_kind = np.ascontiguousarray(np.empty(0) if trig_kind is None else trig_kind, np.int64)
    state = np.array([-1, 0, -1], np.int64)
    total = 0
    with open(path, "wb") as f:
        f.write(raw_header(encoding, width, height) if header is None else header)
        n = len(t)
        j = 0
        prev = int(min(t[0] if n else 0, trig_t[0] if len(trig_t) else 0))
        for i in range(0, max(n, 1), chunk):
            e = min(n, i + chunk)
            # triggers up to this chunk's last event (all remaining ones with the last chunk)
            tj = len(trig_t) if e >= n else int(np.searchsorted(trig_t, t[e - 1], side="right"))
            ts, tk = trig_t[j:tj], trig_kind[j:tj]
            last = max(int(t[e - 1]) if e > i else 0, int(ts[-1]) if len(ts) else 0)
            span = max(0, last - prev)
            bound = evt3_words_bound if encoding == "evt3" else evt2_words_bound
            cap = bound(e - i, len(ts), span)
            out = np.empty(cap, dtype=np.int64)
            k = enc(t[i:e], x[i:e], y[i:e], p[i:e], ts, tk, state, out)
            f.write(out[:k].astype(np.dtype(dtype).newbyteorder("<")).tobytes())
            total += k
            j = tj
            prev = last
    return total


def synthetic_events(n: int, width: int = 1280, height: int = 720, seed: int = 0, rate_mev_s: float = 5.0):
    """Events shaped like a real CD stream: bursts along rows, shared timestamps, mixed polarity.

    Returns ``(t, x, y, p)``; t is non-decreasing µs at about ``rate_mev_s`` M events/s.
    """
    rng = np.random.default_rng(seed)
    mean_run = 4.0
    groups = int(n / (mean_run * 0.75 * 0.9)) + 16
    run = rng.integers(1, 8, groups)
    gt = np.cumsum(rng.poisson(mean_run / rate_mev_s, groups)).astype(np.int64)
    gy = rng.integers(0, height, groups)
    gx = rng.integers(0, width - 8, groups)
    gp = rng.choice(np.array([-1, 1], np.int8), groups)
    idx = np.repeat(np.arange(groups), run)
    off = np.arange(idx.size) - np.repeat(np.cumsum(run) - run, run)
    keep = rng.random(idx.size) < 0.75
    idx, off = idx[keep][:n], off[keep][:n]
    return gt[idx], (gx[idx] + off).astype(np.uint16), gy[idx].astype(np.uint16), gp[idx]


# benchmark -----------------------------------------------------------------------
def _evsort_reader(path: Path, encoding: str) -> Callable[[], int]:
    from evsort.inspection.io import open_recording

    def run() -> int:
        n = 0
        # The format is named, as the peers are told they read EVT files.
        with open_recording(path, format=encoding) as r:
            for c in r.chunks():
                n += len(c.events)
        return n

    return run


def _faery_reader(path: Path) -> Callable[[], int] | None:
    try:
        from faery.extension import evt
    except ImportError:
        return None

    def run() -> int:
        n = 0
        with evt.Decoder(str(path), (1280, 720), None) as d:
            for packet in d:
                n += len(packet["events"])
        return n

    return run


def _expelliarmus_reader(path: Path, encoding: str) -> Callable[[], int] | None:
    try:
        import expelliarmus
    except ImportError:
        return None

    def run() -> int:
        return len(expelliarmus.Wizard(encoding=encoding).read(str(path)))

    return run


def _bench_file(path: Path, encoding: str, label: str, repeat: int) -> list[BenchRow]:
    impls = [
        (name, fn)
        for name, fn in (
            ("evsort", _evsort_reader(path, encoding)),
            ("faery", _faery_reader(path)),
            ("expelliarmus", _expelliarmus_reader(path, encoding)),
        )
        if fn is not None
    ]
    slowest = 0.0
    for _, fn in impls:
        _, sec = best_of(fn, 1)  # warm-up: numba compilation, page cache
        slowest = max(slowest, sec)
    # Round-robin repeats, best of each: on a shared machine every implementation
    # then sees the same background load. Short files get more rounds (up to
    # about a quarter second per implementation) so one quiet moment is caught.
    rounds = max(repeat, min(50, int(0.25 / max(slowest, 1e-4))))
    best = {name: (0, float("inf")) for name, _ in impls}
    for _ in range(rounds):
        for name, fn in impls:
            n, sec = best_of(fn, 1)
            if sec < best[name][1]:
                best[name] = (n, sec)
    return [BenchRow(f"read {encoding}", name, n, sec, extra={"file": label}) for name, (n, sec) in best.items()]


def bench_prophesee(paths: Sequence[os.PathLike | str] = (), *, synthetic_events_n: int = SYNTHETIC_EVENTS, repeat: int = 5) -> list[BenchRow]:
    """Time evsort, faery and expelliarmus reading EVT 2.0 / EVT 3.0 files.

    Parameters
    ----------
    paths : sequence of path-like
        RAW files to time (other formats are skipped).
    synthetic_events_n : int
        Events in each synthetic long file (one EVT 2.0, one EVT 3.0); 0 skips them.
    repeat : int
        Timed rounds; each round runs every implementation once, and each
        implementation's best round is kept.

    Returns
    -------
    list of BenchRow
        One row per file and implementation; ``extra["file"]`` names the file.
    """
    from evsort.inspection.io import detect_format

    rows: list[BenchRow] = []
    for p in map(Path, paths):
        fmt = detect_format(p)
        if fmt in ("evt2", "evt3"):
            rows += _bench_file(p, fmt, p.name, repeat)
    if synthetic_events_n > 0:
        t, x, y, pol = synthetic_events(synthetic_events_n)
        with tempfile.TemporaryDirectory(prefix="evsort-bench-") as tmp:
            for enc in ("evt2", "evt3"):
                f = Path(tmp) / f"synthetic_{enc}.raw"
                write_raw(f, enc, t, x, y, pol, 1280, 720)
                rows += _bench_file(f, enc, f"synthetic {synthetic_events_n / 1e6:g}M events", repeat)
                f.unlink()
    return rows
