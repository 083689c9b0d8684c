import numpy as np
import pytest

from evsort.inspection.events import Events, InvalidEventsError, polarity_from_any


def make(n=10, w=8, h=6):
    t = np.arange(n, dtype=np.int64) * 10
    x = np.arange(n) % w
    y = np.arange(n) % h
    p = np.where(np.arange(n) % 2, 1, -1)
    return Events(t, x, y, p, w, h)


def test_columns_have_model_dtypes_and_are_contiguous():
    e = make()
    assert e.t.dtype == np.int64 and e.x.dtype == np.uint16 and e.y.dtype == np.uint16 and e.p.dtype == np.int8
    assert all(a.flags.c_contiguous for a in (e.t, e.x, e.y, e.p))


def test_slice_is_a_view_and_time_slice_is_half_open():
    e = make()
    s = e[2:5]
    assert np.shares_memory(s.t, e.t)
    assert list(e.time_slice(20, 50).t) == [20, 30, 40]
    assert len(e.time_slice(1000, 2000)) == 0
    assert len(e[3]) == 1 and e[3].t[0] == 30


def test_concatenate_round_trip():
    e = make(20)
    parts = [e[:7], e[7:13], e[13:]]
    assert Events.concatenate(parts) == e


def test_structured_conversions_round_trip():
    e = make(12)
    for style in ("tonic", "metavision"):
        arr = e.to_structured(style)
        assert set(np.unique(arr["p"])) <= {0, 1}
        assert Events.from_structured(arr, e.width, e.height) == e


def test_polarity_mapping():
    assert list(polarity_from_any([True, False])) == [1, -1]
    assert list(polarity_from_any(np.array([0, 1, 1], np.uint8))) == [-1, 1, 1]
    assert list(polarity_from_any(np.array([-1, 1], np.int8))) == [-1, 1]


def test_validation_names_the_first_bad_event():
    e = make()
    assert e.first_problem() is None
    t = e.t.copy()
    t[4] = 5
    bad = Events(t, e.x, e.y, e.p, e.width, e.height)
    assert bad.first_problem() == ("timestamp goes backwards", 4)
    x = e.x.copy()
    x[6] = 8
    with pytest.raises(InvalidEventsError, match="event 6: pixel outside"):
        Events(e.t, x, e.y, e.p, e.width, e.height).validate()
    # a time step back drops only that event, not all that follow
    assert list(np.flatnonzero(~bad.valid_mask())) == [4]
    # the previous chunk's last time counts
    assert e.first_problem(t_prev=15) == ("timestamp goes backwards", 0)


def test_dv_event_store_round_trip():
    dv = pytest.importorskip("dv_processing")
    e = make(50, 20, 10)
    store = e.to_dv()
    assert isinstance(store, dv.EventStore)
    back = Events.from_dv(store).with_sensor(e.width, e.height)
    assert back == e
