"""The filter kernels' fast paths: the 4-cell vector count, events written four at a
time, the polarity-specialised and hot-pixel variants, and the shared output columns."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from evsort.inspection.events import Events
from evsort.inspection.packets import Packet
from evsort.plugins.filters import (
    HotPixelFilter,
    HotPixelMask,
    PolaritySelect,
    RefractoryFilter,
    SpatioTemporalFilter,
)
from evsort.plugins.filters._compact import OutputColumns, filter_by_polarity
from evsort.plugins.filters._simd import count_recent
from evsort.plugins.filters.noise import stc_decisions


@numba.njit
def _count(ts, c, stride, lim, radius):
    # numba compiles one version per constant radius
    if radius == 1:
        return count_recent(ts, c, stride, lim, 1)
    if radius == 2:
        return count_recent(ts, c, stride, lim, 2)
    return count_recent(ts, c, stride, lim, 3)


def test_vector_count_reads_the_eight_neighbours_only():
    stride = 5
    ts = np.zeros(5 * stride + 1, np.int32)  # 5 rows of 5 cells, one spare cell
    c = 2 * stride + 2  # centre of the middle row
    block = np.array([[7, 8, 9], [10, 11, 12], [13, 14, 15]], np.int32)
    for r in range(3):
        ts[c + (r - 1) * stride - 1 : c + (r - 1) * stride + 2] = block[r]
    # column x + 2 of each row (read as the fourth lane) and the rows above and below: never counted
    for r in range(5):
        ts[r * stride + 4] = 100
    ts[0:5] = 100
    ts[4 * stride : 5 * stride + 1] = 100
    assert _count(ts, c, stride, 100, 1) == 0
    assert _count(ts, c, stride, 7, 1) == 8  # the own cell (11) is not counted
    assert _count(ts, c, stride, 11, 1) == 4  # 12, 13, 14, 15
    assert _count(ts, c, stride, 16, 1) == 0
    ts[c] = 1000  # the own cell never counts, however recent
    assert _count(ts, c, stride, 16, 1) == 0
    assert _count(ts, np.uint64(c), np.uint64(stride), np.int32(9), 1) == 6  # unsigned indices, int32 limit


@pytest.mark.parametrize("radius", [1, 2, 3])
def test_vector_count_against_a_plain_count(radius):
    rng = np.random.default_rng(radius)
    side = 2 * radius + 1
    stride = side + 6
    rows = side + 4
    ts = rng.integers(-50, 50, rows * stride + 8).astype(np.int32)  # the spare cells hold values too
    for cy in range(radius, rows - radius):
        for cx in range(radius, stride - radius - 3):
            c = cy * stride + cx
            for lim in (-60, -10, 0, 25, 60):
                block = ts[
                    [c + dv * stride + du for dv in range(-radius, radius + 1) for du in range(-radius, radius + 1)]
                ]
                want = int((block >= lim).sum()) - int(ts[c] >= lim)
                assert _count(ts, c, stride, lim, radius) == want, (cy, cx, lim)


@pytest.mark.parametrize("k,radius", [(1, 1), (2, 1), (3, 1), (1, 2), (3, 2), (1, 3), (5, 3)])
@pytest.mark.parametrize("same_polarity", [False, True])
@pytest.mark.parametrize("with_hot", [False, True])
def test_stage_output_matches_the_reference_for_every_kernel(
    stream, run_stage, tmp_path, k, radius, same_polarity, with_hot, reference
):
    # packets of 1, 2, 3, 4, 5, 6, 7 ... events: the four-at-a-time loops and their tails
    e = stream(n=3000, seed=100 + k * 10 + radius + 2 * same_polarity + 4 * with_hot)
    hot = None
    kw = {}
    if with_hot:
        # corners (the far corner's reads touch the spare cells), an edge, a cluster in the middle
        mask = HotPixelMask(e.width, e.height, [[0, 0], [e.width - 1, e.height - 1], [0, 7], [10, 7], [9, 8], [10, 8]])
        hot = mask.as_image()
        kw["hot_pixel_mask"] = str(mask.save(tmp_path / "hot.json"))
    cuts = np.cumsum(np.arange(1, 80))
    cuts = tuple(int(c) for c in cuts[cuts < len(e)])
    st = SpatioTemporalFilter(k=k, radius=radius, same_polarity=same_polarity, dt_us=600, **kw)
    got = run_stage(st, e, cuts=cuts)
    want = reference(e, 600, k, radius, same_polarity, hot)
    assert 0 < want.sum() < len(e)
    assert got == e[np.flatnonzero(want)]
    # the decision kernels agree (one call over the whole stream)
    dec = stc_decisions(e, dt_us=600, k=k, radius=radius, same_polarity=same_polarity, hot=hot)
    assert np.array_equal(dec, want)


@pytest.mark.parametrize("k", [1, 2])
@pytest.mark.parametrize("same_polarity", [False, True])
def test_fused_hot_pixels_equal_the_two_stages_on_every_cut(stream, run_stage, tmp_path, k, same_polarity):
    e = stream(n=5000, width=24, height=18, seed=7 + k + 2 * same_polarity)
    mask = HotPixelMask(e.width, e.height, [[12, 9], [11, 9], [23, 17], [0, 17], [23, 0]])
    path = str(mask.save(tmp_path / "hot.json"))
    for cuts in ((), (1, 2, 3, 4, 5, 9), tuple(range(7, 5000, 333))):
        fused = run_stage(
            SpatioTemporalFilter(k=k, dt_us=900, same_polarity=same_polarity, hot_pixel_mask=path), e, cuts
        )
        first = run_stage(HotPixelFilter(mask=path), e, cuts)
        two = run_stage(SpatioTemporalFilter(k=k, dt_us=900, same_polarity=same_polarity), first, (13, 400))
        assert fused == two
        assert 0 < len(fused) < len(first) < len(e)


def _packets(e: Events, size: int):
    for a in range(0, len(e), size):
        part = e[a : a + size]
        yield Packet(part, int(part.t[0]), int(part.t[-1]) + 1)


@pytest.mark.parametrize("make", [
    lambda: SpatioTemporalFilter(k=2, dt_us=800),
    lambda: SpatioTemporalFilter(k=1, dt_us=800),
    lambda: HotPixelFilter(pixels=[[10, 7], [3, 3]]),
    lambda: PolaritySelect(keep="on"),
    lambda: RefractoryFilter(period_us=300),
], ids=["stc k=2", "stc k=1", "hot_pixels", "polarity", "refractory"])
def test_kept_packets_stay_intact_and_dropped_ones_free_their_memory(stream, make):
    e = stream(n=6000, seed=21)
    # downstream keeps every packet: later packets must not overwrite earlier ones
    st = make()
    kept = [st.process(p).events for p in _packets(e, 97)]
    copies = [k.copy() for k in kept]
    more = [st.process(p).events for p in _packets(stream(n=3000, span_us=40_000, seed=22), 97)]
    assert all(a == b for a, b in zip(kept, copies))
    assert sum(len(k) for k in kept) > 0 and len(more) > 0
    whole = make()
    assert Events.concatenate(kept) == Events.concatenate([whole.process(p).events for p in _packets(e, 6000)])
    # downstream drops every packet: each is written where the previous one was (still in the cache)
    st = make()
    starts = set()
    for p in _packets(e, 97):
        out = st.process(p).events
        starts.add(out.t.__array_interface__["data"][0])
        del out  # the packet is dropped
    assert len(starts) == 1


def test_output_columns_layout_and_growth():
    out = OutputColumns(block=8)
    at = out.reserve(5)
    assert at == 0 and out.t.shape == (8,) and out.buf.shape == (13 * 8,)
    src = Events(np.arange(5, dtype=np.int64) * 10, np.arange(5), np.arange(5) + 1, [1, -1, 1, 1, -1], 8, 8)
    m = filter_by_polarity(src.t, src.x, src.y, src.p, np.int8(1), out.buf, at)
    first = out.events(at, m, 8, 8)
    assert first == src[np.array([0, 2, 3])]
    # the buffer holds the columns one after the other: t, x, y, p
    assert out.buf[:24].view(np.int64).tolist() == [0, 20, 30] and out.buf[64:70].view(np.uint16).tolist() == [0, 2, 3]
    # the first packet is still referenced: the next one goes behind it, then into a new block
    assert out.reserve(3) == 3
    assert out.reserve(6) == 0 and out.t.shape == (8,)
    assert first == src[np.array([0, 2, 3])]
    big = out.reserve(100)
    assert big == 0 and out.t.shape == (100,)
