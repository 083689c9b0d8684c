"""Writing Prophesee RAW files (EVT 2.0 / EVT 3.0).

The encoders live beside their decoders (:func:`.evt2.encode_evt2`,
:func:`.evt3.encode_evt3`); this module adds the Metavision-style header and
encodes a recording chunk by chunk, so memory stays bounded.

The encoders write spec-conformant words: EVT 2.0 CD/TIME_HIGH/EXT_TRIGGER,
and EVT 3.0 TIME_HIGH/TIME_LOW/ADDR_Y/ADDR_X plus VECT_BASE_X + VECT_12 (+ VECT_8)
for runs of events that share time, row and polarity. They emit extra
TIME_HIGH words across gaps (EVT 3.0: every value, as sensors do) so decoders
keep the loop count.
"""

from __future__ import annotations

import numpy as np

from ..events import Events, Triggers
from .evt2 import encode_evt2, evt2_words_bound
from .evt3 import encode_evt3, evt3_words_bound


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
    events: Events,
    *,
    triggers: Triggers | None = None,
    header: bytes | None = None,
    chunk: int = 1 << 20,
) -> int:
    """Write events (and triggers) as a RAW file; returns the number of words.

    ``encoding`` is ``"evt2"`` or ``"evt3"``; the header names ``events``' sensor size unless ``header`` replaces
    it. Events are encoded ``chunk`` at a time (bounded memory); triggers are merged into the first chunks by time.
    """
    enc, dtype = {"evt2": (encode_evt2, np.uint32), "evt3": (encode_evt3, np.uint16)}[encoding]
    t, x, y, p = events.t, events.x, events.y, events.p
    width, height = events.width, events.height
    trig_t = np.ascontiguousarray(np.empty(0) if triggers is None else triggers.t, np.int64)
    trig_kind = np.ascontiguousarray(np.empty(0) if triggers is None else triggers.kind, np.int64)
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
