"""Spatio-temporal correlation / background-activity filter: known answers, a brute-force
reference, state across packets, the fused hot-pixel pass and dv-processing on a real file."""

from __future__ import annotations

import numpy as np
import pytest

from evsort.inspection.errors import ConfigError
from evsort.inspection.events import Events
from evsort.inspection.packets import Packet
from evsort.inspection.stages import StreamContext
from evsort.plugins.filters import (
    BackgroundActivityFilter,
    HotPixelFilter,
    HotPixelMask,
    SpatioTemporalFilter,
)
from evsort.plugins.filters.noise import StcState, stc_decisions, stc_filter


def dec(events, **kw):
    return stc_decisions(events, **kw)


@pytest.mark.parametrize("k", [1, 2])
def test_isolated_events_are_dropped(ev, k):
    e = ev([(0, 2, 2, 1), (100, 9, 9, 1), (200, 5, 2, -1), (300, 13, 8, 1)])
    assert not dec(e, dt_us=10_000, k=k).any()


def test_supported_event_kept_and_the_first_of_a_pair_dropped(ev):
    e = ev([(0, 4, 4, 1), (500, 5, 5, 1)])
    assert dec(e, dt_us=1000, k=1).tolist() == [False, True]


def test_window_is_inclusive_at_exactly_dt(ev):
    dt = 1000
    on_edge = ev([(0, 4, 4, 1), (dt, 5, 4, 1)])
    past = ev([(0, 4, 4, 1), (dt + 1, 5, 4, 1)])
    # k = 1 runs jAER's map; k = 2 (with a second supporter) the counting map
    assert dec(on_edge, dt_us=dt, k=1)[1]
    assert not dec(past, dt_us=dt, k=1)[1]
    two = ev([(0, 4, 4, 1), (0, 6, 4, 1), (dt, 5, 4, 1)])
    two_late = ev([(0, 4, 4, 1), (0, 6, 4, 1), (dt + 1, 5, 4, 1)])
    assert dec(two, dt_us=dt, k=2)[2]
    assert not dec(two_late, dt_us=dt, k=2)[2]


@pytest.mark.parametrize("k", [1, 2])
def test_own_pixel_never_supports_itself(ev, k):
    # a pixel firing fast (hot or flickering) gets no support from its own events
    e = ev([(i * 10, 7, 7, 1) for i in range(20)])
    assert not dec(e, dt_us=5000, k=k).any()


def test_k2_needs_two_distinct_supporters(ev):
    same_neighbour_twice = ev([(0, 4, 4, 1), (10, 4, 4, 1), (20, 5, 5, 1)])
    two_neighbours = ev([(0, 4, 4, 1), (10, 6, 6, 1), (20, 5, 5, 1)])
    assert not dec(same_neighbour_twice, dt_us=1000, k=2)[2]
    assert dec(same_neighbour_twice, dt_us=1000, k=1)[2]
    assert dec(two_neighbours, dt_us=1000, k=2)[2]
    three = ev([(0, 4, 4, 1), (10, 6, 6, 1), (20, 4, 6, 1), (30, 5, 5, 1)])
    assert dec(three, dt_us=1000, k=3)[3]
    assert not dec(two_neighbours, dt_us=1000, k=3)[2]


@pytest.mark.parametrize("k", [1, 2])
def test_sensor_borders_and_no_wrap_around(ev, k):
    w, h = 16, 12
    # corners: supported by their one diagonal neighbour (k=1) / two neighbours (k=2)
    corner = ev([(0, 1, 1, 1), (0, 0, 1, 1), (10, 0, 0, 1)], w, h)
    far = ev([(0, w - 2, h - 2, 1), (0, w - 1, h - 2, 1), (10, w - 1, h - 1, 1)], w, h)
    assert dec(corner, dt_us=100, k=k)[2]
    assert dec(far, dt_us=100, k=k)[2]
    # the last column of a row and the first of the next are not neighbours
    # (a flat map without padding would make them so); same for first/last rows
    wrap_x = ev([(0, w - 1, 3, 1), (0, w - 1, 4, 1), (10, 0, 4, 1)], w, h)
    wrap_y = ev([(0, 5, h - 1, 1), (0, 6, h - 1, 1), (10, 5, 0, 1)], w, h)
    assert not dec(wrap_x, dt_us=100, k=1)[2]
    assert not dec(wrap_y, dt_us=100, k=1)[2]


def test_radius_two_reaches_two_pixels(ev):
    e = ev([(0, 3, 3, 1), (10, 5, 5, 1)])
    assert not dec(e, dt_us=100, k=1, radius=1)[1]
    assert dec(e, dt_us=100, k=1, radius=2)[1]
    assert not dec(e, dt_us=100, k=1, radius=2)[0]
    e3 = ev([(0, 3, 3, 1), (0, 7, 7, 1), (10, 5, 5, 1)])
    assert dec(e3, dt_us=100, k=2, radius=2)[2]


@pytest.mark.parametrize("k", [1, 2])
def test_same_polarity_rule(ev, k):
    rows = [(0, 4, 4, -1), (0, 6, 4, -1), (10, 5, 4, 1)]
    e = ev(rows)
    assert dec(e, dt_us=100, k=k, same_polarity=False)[2]
    assert not dec(e, dt_us=100, k=k, same_polarity=True)[2]
    e_same = ev([(0, 4, 4, 1), (0, 6, 4, 1), (10, 5, 4, 1)])
    assert dec(e_same, dt_us=100, k=k, same_polarity=True)[2]


@pytest.mark.parametrize("k", [1, 2, 3])
@pytest.mark.parametrize("radius", [1, 2])
@pytest.mark.parametrize("same_polarity", [False, True])
def test_matches_the_plain_reference(stream, k, radius, same_polarity, reference):
    e = stream(n=3000, seed=k * 10 + radius + same_polarity)
    kept = []
    for dt in (50, 400, 3000):
        got = dec(e, dt_us=dt, k=k, radius=radius, same_polarity=same_polarity)
        want = reference(e, dt, k, radius, same_polarity)
        assert np.array_equal(got, want), (dt, int(np.flatnonzero(got != want)[0]))
        kept.append(int(want.sum()))
    assert kept[0] < kept[-1] and 0 < kept[-1] < len(e)  # the stream exercises both outcomes


@pytest.mark.parametrize("k", [1, 2])
def test_state_persists_across_packets_and_reset_clears_it(ev, run_stage, stream, k):
    e = stream(n=2500, seed=3)
    whole = stc_filter(e, dt_us=500, k=k)
    st = SpatioTemporalFilter(k=k, dt_us=500)
    assert run_stage(st, e, cuts=(1, 7, 500, 1200, 1201)) == whole
    # a supporter in the previous packet counts...
    st = SpatioTemporalFilter(k=1, dt_us=1000)
    st.process(Packet(ev([(0, 4, 4, 1)]), 0, 1))
    assert len(st.process(Packet(ev([(10, 5, 4, 1)]), 10, 11)).events) == 1
    # ...until reset
    st.reset()
    st.process(Packet(ev([(20, 4, 4, 1)]), 20, 21))
    st.reset()
    assert len(st.process(Packet(ev([(30, 5, 4, 1)]), 30, 31)).events) == 0


def test_long_streams_rebase_the_int32_maps(ev):
    # times beyond 2**31 µs after the first event (and a big absolute origin) keep working
    t0 = 1_605_537_493_718_345
    gap = 3 * 2**30
    rows = [(t0, 4, 4, 1), (t0 + 10, 5, 4, 1), (t0 + 20, 6, 4, 1),
            (t0 + gap, 4, 4, 1), (t0 + gap + 10, 6, 4, 1), (t0 + gap + 20, 5, 4, 1), (t0 + gap + 5000, 5, 5, 1)]
    e = ev(rows)
    for k, want in ((1, [0, 1, 1, 0, 0, 1, 0]), (2, [0, 0, 0, 0, 0, 1, 0])):
        st = SpatioTemporalFilter(k=k, dt_us=1000)
        outs = [st.process(Packet(e[i : i + 1], int(e.t[i]), int(e.t[i]) + 1)).events for i in range(len(e))]
        assert [len(o) for o in outs] == want, k


def test_stage_keeps_packet_span_and_side_streams(ev):
    pk = Packet(ev([(0, 4, 4, 1), (5, 5, 4, 1)]), 0, 500, extra={"a": 1})
    out = SpatioTemporalFilter(k=1).process(pk)
    assert (out.t_start, out.t_end, out.extra) == (0, 500, {"a": 1})
    assert out.events.sensor_size == (16, 12)


def test_config_schema_ranges_units_and_errors():
    f = SpatioTemporalFilter.Config.model_fields
    assert f["dt_us"].json_schema_extra == {"unit": "us"}
    assert SpatioTemporalFilter().config.k == 2 and BackgroundActivityFilter().config.k == 1
    with pytest.raises(ConfigError, match=r"stc\.dt_us"):
        SpatioTemporalFilter(dt_us=0)
    with pytest.raises(ConfigError, match="exceeds the 8 neighbours"):
        SpatioTemporalFilter(k=9)
    SpatioTemporalFilter(k=9, radius=2)
    with pytest.raises(ConfigError, match="unknown parameter"):
        SpatioTemporalFilter(dt=5)


def test_configure_while_running(ev):
    st = SpatioTemporalFilter(k=1, dt_us=100)
    st.process(Packet(ev([(0, 4, 4, 1)]), 0, 1))
    st.configure(dt_us=5000)  # keeps the maps
    assert len(st.process(Packet(ev([(1000, 5, 4, 1)]), 1000, 1001)).events) == 1
    st.configure(k=2)  # another map layout: starts clean
    assert len(st.process(Packet(ev([(1010, 4, 5, 1)]), 1010, 1011)).events) == 0
    with pytest.raises(ConfigError):
        st.configure(k=0)
    assert st.config.k == 2


@pytest.mark.parametrize("k", [1, 2])
def test_fused_hot_pixels_equal_hot_pixel_stage_then_stc(tmp_path, stream, run_stage, k, reference):
    e = stream(n=4000, seed=11)
    mask = HotPixelMask(e.width, e.height, [[10, 7], [9, 8], [11, 7], [0, 0]])
    path = mask.save(tmp_path / "hot.json")
    fused = run_stage(SpatioTemporalFilter(k=k, dt_us=800, hot_pixel_mask=str(path)), e, cuts=(100, 2000))
    hp = HotPixelFilter(mask=str(path))
    two = run_stage(SpatioTemporalFilter(k=k, dt_us=800), run_stage(hp, e), cuts=(50,))
    assert fused == two
    want = reference(e, 800, k, 1, False, hot=mask.as_image())
    assert len(fused) == int(want.sum())
    assert not np.isin(fused.y.astype(int) * e.width + fused.x, mask.flat_indices).any()


def test_mask_for_another_sensor_is_a_config_error(tmp_path):
    path = HotPixelMask(346, 260, [[1, 1]]).save(tmp_path / "m.json")
    st = SpatioTemporalFilter(hot_pixel_mask=str(path))
    with pytest.raises(ConfigError, match="346x260 sensor, the stream is 240x180"):
        st.setup(StreamContext(240, 180))


def test_state_rejects_another_sensor(ev):
    state = StcState(16, 12, k=2)
    with pytest.raises(ConfigError, match="16x12"):
        state.decide(ev([(0, 1, 1, 1)], 20, 20), 100, np.empty(1, np.uint8))


# --- dv-processing on a real recording -----------------------------------------------------


def _dv_recording(path):
    dv = pytest.importorskip("dv_processing")
    rec = dv.io.MonoCameraRecording(str(path))
    parts = []
    while rec.isRunning():
        b = rec.getNextEventBatch()
        if b is not None and len(b):
            parts.append(b.numpy())
    a = np.concatenate(parts)
    w, h = rec.getEventResolution()
    return Events(a["timestamp"], a["x"], a["y"], np.where(a["polarity"] > 0, 1, -1), w, h)


def _dv_decisions(events: Events, dt_us: int) -> np.ndarray:
    import datetime

    import dv_processing as dv

    f = dv.noise.BackgroundActivityNoiseFilter((events.width, events.height), datetime.timedelta(microseconds=dt_us))
    retain = f.retain
    return np.fromiter(
        (retain(dv.Event(t, x, y, p > 0)) for t, x, y, p in
         zip(events.t.tolist(), events.x.tolist(), events.y.tolist(), events.p.tolist())),
        dtype=bool, count=len(events),
    )


def _compare_with_dv(e: Events, dts) -> dict:
    extras = {}
    for dt in dts:
        theirs = _dv_decisions(e, dt)
        assert np.array_equal(dec(e, dt_us=dt - 1, k=1), theirs), dt
        ours = dec(e, dt_us=dt, k=1)
        assert not (theirs & ~ours).any()
        extra = np.flatnonzero(ours & ~theirs)
        # every extra event has its newest supporter exactly dt before it
        gaps = reference_newest_gap(e, extra)
        assert np.all(gaps == dt), (dt, np.unique(gaps))
        assert 0.02 < theirs.mean() < 0.99 and theirs.sum() > 1000
        extras[dt] = len(extra)
    return extras


@pytest.mark.real_data
def test_k1_against_dv_processing_background_activity_filter(real):
    """k = 1 decisions against dv-processing's BackgroundActivityNoiseFilter on real files.

    The two rules differ in one place: dv-processing keeps an event when its newest
    neighbouring event is *less than* dt old (``t - t_s < dt``), evsort (like jAER)
    when it is *at most* dt old (``t - t_s <= dt``). Both exclude the pixel's own
    events, use the 8-neighbourhood, clip at the borders and update the map with
    every event. (dv-processing's map also starts at time 0 — see
    :func:`test_dv_processing_rule_differences_on_hand_made_events`; these files'
    first timestamps are far above dt, so that never matters here.) Hence:

    * evsort with ``dt - 1`` gives exactly dv-processing's decisions with ``dt``;
    * evsort with ``dt`` keeps a superset, and every extra event has its newest
      supporter exactly ``dt`` µs before it. On the DAVIS240C file that is 63 of
      374,296 events at dt = 2000 µs; on the DVXplorer file none at all.
    """
    from evsort.inspection.io import open_recording

    with open_recording(real("aedat2/davis240c_IMU_rotDisk.aedat")) as r:
        davis = r.read_all().events
    assert davis.sensor_size == (240, 180)
    assert _compare_with_dv(davis, (2000,)) == {2000: 63}
    dvx = _dv_recording(real("aedat4/dvxplorer_320x240_tonic_sample.aedat4"))
    assert dvx.sensor_size == (320, 240) and len(dvx) == 111954
    assert _compare_with_dv(dvx, (500, 10_000)) == {500: 0, 10_000: 0}


def test_dv_processing_rule_differences_on_hand_made_events(ev):
    """Where the decisions differ by construction: the inclusive window and the empty map at start."""
    pytest.importorskip("dv_processing")
    dt = 1000
    t0 = 10**9
    edge = ev([(t0, 4, 4, 1), (t0 + dt, 5, 4, 1), (t0 + 3 * dt, 8, 8, 1), (t0 + 3 * dt + dt - 1, 9, 8, 1)])
    assert dec(edge, dt_us=dt, k=1).tolist() == [False, True, False, True]
    assert _dv_decisions(edge, dt).tolist() == [False, False, False, True]
    # dv-processing's map starts at t = 0: before t = dt every event looks supported
    start = ev([(10, 4, 4, 1), (20, 10, 10, -1)])
    assert _dv_decisions(start, dt).tolist() == [True, True]
    assert dec(start, dt_us=dt, k=1).tolist() == [False, False]


def reference_newest_gap(events: Events, idx: np.ndarray) -> np.ndarray:
    """For each event index, the age of its newest neighbouring (not own) earlier event."""
    w, h = events.width, events.height
    last = np.full((h + 2, w + 2), -(10**18), dtype=np.int64)
    want = set(int(i) for i in idx)
    out = {}
    for i in range(len(events)):
        t, x, y = int(events.t[i]), int(events.x[i]) + 1, int(events.y[i]) + 1
        if i in want:
            block = last[y - 1 : y + 2, x - 1 : x + 2].copy()
            block[1, 1] = -(10**18)
            out[i] = t - int(block.max())
        last[y, x] = t
    return np.array([out[int(i)] for i in idx], dtype=np.int64)


def test_time_going_back_starts_clean_but_keeps_hot_pixels(tmp_path, ev):
    # a second stream through the same stage without reset(): old maps must not leak into it
    path = HotPixelMask(16, 12, [[8, 8]]).save(tmp_path / "m.json")
    st = SpatioTemporalFilter(k=2, dt_us=10**6, hot_pixel_mask=str(path))
    late = ev([(5_000_000, 4, 4, 1), (5_000_001, 6, 4, 1), (5_000_002, 5, 4, 1)])
    assert st.process(Packet(late, 5_000_000, 5_000_003)).events.t.tolist() == [5_000_002]
    early = ev([(10, 5, 5, 1), (20, 8, 8, 1), (30, 7, 7, 1), (40, 9, 9, 1), (50, 8, 9, 1)])
    # (5, 5) would count the old (4, 4) and (6, 4) as supporters if the maps survived;
    # the hot (8, 8) leaves no trace, so (7, 7), (9, 9) have no supporter and (8, 9) only (9, 9)
    assert st.process(Packet(early, 10, 51)).events.t.tolist() == []
    # (8, 10): supported by (8, 9) and (9, 9)
    assert st.process(Packet(ev([(60, 8, 10, 1)]), 60, 61)).events.t.tolist() == [60]
