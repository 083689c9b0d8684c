"""Streaming is bounded in memory: a 10× longer recording does not need more memory.

For every format evsort can write or encode, a synthetic recording of
``SMALL`` events (already a few reader chunks long, so the reader is in its
steady state) and one of ``10 × SMALL`` events are streamed to the end. The peak
memory the streaming allocates — numpy and Python allocations as tracemalloc
sees them — must stay within 1.1× that of the short file plus 1 MiB; the growth
of the resident set of a fresh process (which also sees memory numba and C
libraries allocate) within 1.1× plus 16 MiB. Memory, not time, is asserted.
"""

from __future__ import annotations

import tracemalloc

import pytest

from evsort.app.bench.readers_cli import stream_memory
from evsort.inspection.io import open_recording
from evsort.inspection.io.base import MAX_CHUNK_EVENTS
from evsort.inspection.synthetic_recording import (
    producible_formats,
    write_synthetic_any,
)

#: a bit over two full reader chunks
SMALL = 2 * MAX_CHUNK_EVENTS + 400_000
#: Formats whose reader is known to hold a whole recording in memory (strict: remove once fixed).
KNOWN_UNBOUNDED: dict[str, str] = {}
FORMATS = [
    pytest.param(
        (f, ext),
        id=f,
        marks=[pytest.mark.xfail(strict=True, reason=KNOWN_UNBOUNDED[f])] if f in KNOWN_UNBOUNDED else [],
    )
    for f, ext in sorted(producible_formats().items())
]

pytestmark = pytest.mark.slow


def _stream(path) -> tuple[int, int]:
    """Events and the largest chunk while streaming ``path``."""
    n = biggest = 0
    with open_recording(path) as r:
        for chunk in r.chunks():
            n += len(chunk.events)
            biggest = max(biggest, len(chunk.events))
    return n, biggest


def _traced_peak(path) -> tuple[int, int, int]:
    tracemalloc.start()
    try:
        n, biggest = _stream(path)
        return n, biggest, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


@pytest.fixture(scope="module", params=FORMATS)
def pair(request, tmp_path_factory):
    fmt, ext = request.param
    d = tmp_path_factory.mktemp(f"mem-{fmt}")
    small = write_synthetic_any(d / f"small{ext}", SMALL, fmt, seed=1)
    big = write_synthetic_any(d / f"big{ext}", 10 * SMALL, fmt, seed=2)
    yield fmt, small, big
    small.unlink()
    big.unlink()


def test_traced_memory_does_not_grow_with_length(pair):
    fmt, small, big = pair
    _stream(small)  # compile and load the kernels before measuring
    n1, chunk1, peak1 = _traced_peak(small)
    n10, chunk10, peak10 = _traced_peak(big)
    assert (n1, n10) == (SMALL, 10 * SMALL)
    assert max(chunk1, chunk10) <= MAX_CHUNK_EVENTS * 1.1, "chunks must stay bounded"
    assert peak10 <= 1.1 * peak1 + (1 << 20), (
        f"{fmt}: peak {peak1 / 2**20:.1f} MiB for {SMALL:,} events, {peak10 / 2**20:.1f} MiB for 10×"
    )


def test_resident_memory_does_not_grow_with_length(pair):
    fmt, small, big = pair
    a = stream_memory(small)
    b = stream_memory(big, warm=small)
    assert b["events"] == 10 * SMALL
    assert b["rss_growth"] <= 1.1 * a["rss_growth"] + (16 << 20), (
        f"{fmt}: RSS grew {a['rss_growth'] / 2**20:.0f} MiB, then {b['rss_growth'] / 2**20:.0f} MiB for 10×"
    )
