import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from evsort.inspection.events import Events, Frames, RecordingChunk
from evsort.inspection.packets import packetize


def chunks_of(e, sizes):
    i = 0
    for s in sizes:
        yield RecordingChunk(e[i : i + s])
        i += s


def stream(ts, w=4, h=4):
    ts = np.asarray(ts, np.int64)
    return Events(ts, np.zeros_like(ts), np.zeros_like(ts), np.ones_like(ts), w, h)


def test_time_packets_lie_on_a_grid_across_chunk_borders():
    e = stream([1000, 1100, 1499, 1500, 1999, 2600, 2700])
    pk = list(packetize(chunks_of(e, [2, 3, 2]), span_us=500))
    assert [(p.t_start, p.t_end) for p in pk] == [(1000, 1500), (1500, 2000), (2000, 2500), (2500, 3000)]
    assert [len(p) for p in pk] == [3, 2, 0, 2]
    assert sum(len(p) for p in pk) == len(e)


def test_empty_packets_can_be_skipped():
    e = stream([0, 10, 5000, 5010])
    pk = list(packetize([RecordingChunk(e)], span_us=500, emit_empty=False))
    assert [(p.t_start, len(p)) for p in pk] == [(0, 2), (5000, 2)]


def test_count_packets():
    e = stream(np.arange(10) * 7)
    pk = list(packetize(chunks_of(e, [3, 3, 4]), count=4))
    assert [len(p) for p in pk] == [4, 4, 2]
    assert pk[0].t_start == 0 and pk[0].t_end == 22


def test_count_packets_do_not_split_a_microsecond():
    # a cut between two events of one time would give two packets the same span
    e = stream([0, 0, 0, 1, 1, 2, 5, 5])
    for sizes in ([8], [1] * 8, [2, 1, 3, 2]):
        pk = list(packetize(chunks_of(e, sizes), count=2))
        assert [len(p) for p in pk] == [3, 2, 3], sizes
        assert [(p.t_start, p.t_end) for p in pk] == [(0, 1), (1, 2), (2, 6)], sizes


def test_frames_follow_their_packet():
    e = stream([0, 100, 600, 1100])
    fr = Frames(np.array([50, 700]), np.zeros((2, 4, 4), np.uint8))
    pk = list(packetize([RecordingChunk(e, frames=fr)], span_us=500))
    assert [None if p.frames is None else list(p.frames.t) for p in pk] == [[50], [700], None]




@settings(max_examples=150, deadline=None)
@given(
    gaps=st.lists(st.integers(0, 3000), min_size=1, max_size=300),
    cuts=st.lists(st.integers(1, 50), min_size=1, max_size=20),
    span=st.integers(1, 2000),
    emit_empty=st.booleans(),
)
def test_time_packets_partition_the_stream(gaps, cuts, span, emit_empty):
    e = stream(np.cumsum(gaps) + 12345)
    sizes, i = [], 0
    while i < len(e):
        s = cuts[len(sizes) % len(cuts)]
        sizes.append(s)
        i += s
    pk = list(packetize(chunks_of(e, sizes), span_us=span, emit_empty=emit_empty))
    assert Events.concatenate([p.events for p in pk], 4, 4) == e
    for p in pk:
        assert p.t_end - p.t_start == span and p.t_start % span == 0
        assert np.all((p.events.t >= p.t_start) & (p.events.t < p.t_end))
    starts = [p.t_start for p in pk]
    assert starts == sorted(set(starts))
    if emit_empty:
        assert all(b - a == span for a, b in zip(starts, starts[1:]))
    else:
        assert all(len(p) for p in pk)
