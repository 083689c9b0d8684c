"""Event Stream (.es) reader: the real cpphots sample and byte-built DVS / ATIS streams."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from evsort.inspection.errors import FormatError
from evsort.inspection.io import detect_format, open_recording
from evsort.inspection.io.event_stream import EventStreamReader


def header(etype: int, w: int, h: int, version=(2, 0, 0)) -> bytes:
    return b"Event Stream" + bytes(version) + bytes([etype]) + struct.pack("<HH", w, h)


def dvs_event(dt: int, x: int, y: int, on: bool) -> bytes:
    """One DVS event ``dt`` µs after the previous one, with the overflow bytes it needs."""
    out = b"\xff" * (dt // 127)
    return out + bytes([((dt % 127) << 1) | int(on)]) + struct.pack("<HH", x, y)


def atis_event(dt: int, x: int, y: int, pol: bool, is_tc: bool) -> bytes:
    out = b""
    while dt >= 63:
        k = min(3, dt // 63)
        out += bytes([0xFC | k])
        dt -= 63 * k
    return out + bytes([(dt << 2) | (int(pol) << 1) | int(is_tc)]) + struct.pack("<HH", x, y)


@pytest.mark.real_data
def test_real_sample(real):
    path = real("es/atis_cropped_30x32_cpphots_trcl0.es")
    assert detect_format(path) == "event-stream"
    with open_recording(path) as r:
        assert (r.width, r.height) == (30, 32)
        ev = r.read_all().events
    assert len(ev) == 2628
    assert ev.t[-1] == 14727  # 0.0147 s in SOURCES.md


@pytest.mark.real_data
def test_real_sample_agrees_with_faery(real):
    faery = pytest.importorskip("faery")
    path = real("es/atis_cropped_30x32_cpphots_trcl0.es")
    ref = np.concatenate(list(faery.events_stream_from_file(path)))
    ev = open_recording(path).read_all().events
    assert np.array_equal(ev.t, ref["t"].astype(np.int64))
    assert np.array_equal(ev.x, ref["x"]) and np.array_equal(ev.y, ref["y"])
    assert np.array_equal(ev.p > 0, ref["on"])


def test_dvs_deltas_overflows_and_resets(tmp_path):
    body = (
        dvs_event(5, 1, 0, True)
        + b"\xfe" * 5
        + dvs_event(126, 300, 1, False)
        + dvs_event(127, 2, 2, True)
        + dvs_event(1000, 3, 3, False)
    )
    f = tmp_path / "d.es"
    f.write_bytes(header(1, 320, 4) + body)
    r = EventStreamReader(f)
    ev = r.read_all().events
    assert ev.t.tolist() == [5, 131, 258, 1258]
    assert ev.x.tolist() == [1, 300, 2, 3]
    assert ev.y.tolist() == [3, 2, 1, 0]  # stored from the bottom; returned from the top
    assert ev.p.tolist() == [1, -1, 1, -1]


def test_atis_skips_threshold_crossings(tmp_path):
    body = atis_event(3, 1, 1, True, False) + atis_event(10, 2, 2, False, True) + atis_event(200, 3, 3, False, False)
    f = tmp_path / "a.es"
    f.write_bytes(header(2, 8, 8) + body)
    r = EventStreamReader(f)
    ev = r.read_all().events
    assert ev.t.tolist() == [3, 213] and ev.x.tolist() == [1, 3] and ev.p.tolist() == [1, -1]
    assert r.info.metadata["exposure_events_skipped"] == 1


def test_chunk_boundaries_inside_events(tmp_path):
    rng = np.random.default_rng(3)
    dts, xs, ys, ps = (
        rng.integers(0, 400, 300),
        rng.integers(0, 64, 300),
        rng.integers(0, 48, 300),
        rng.integers(0, 2, 300),
    )
    f = tmp_path / "c.es"
    f.write_bytes(
        header(1, 64, 48) + b"".join(dvs_event(int(d), int(x), int(y), bool(p)) for d, x, y, p in zip(dts, xs, ys, ps))
    )
    ev = EventStreamReader(f, chunk_events=7).read_all().events
    assert ev.t.tolist() == np.cumsum(dts).tolist()
    assert ev.x.tolist() == xs.tolist() and ev.y.tolist() == (47 - ys).tolist()


def test_truncated_event_reports_its_first_byte(tmp_path):
    good = header(1, 8, 8) + dvs_event(1, 1, 1, True)
    f = tmp_path / "t.es"
    f.write_bytes(good + dvs_event(1, 2, 2, True)[:3])
    with pytest.raises(FormatError) as e:
        open_recording(f).read_all()
    assert e.value.offset == len(good) and "truncated" in e.value.reason
    r = open_recording(f, repair=True)
    assert len(r.read_all().events) == 1


def test_pixel_outside_the_sensor_points_at_the_event(tmp_path):
    first = header(1, 8, 8) + dvs_event(1, 1, 1, True)
    f = tmp_path / "o.es"
    f.write_bytes(first + dvs_event(1, 9, 1, True))
    with pytest.raises(FormatError, match="outside") as e:
        open_recording(f).read_all()
    assert e.value.offset == len(first)


@pytest.mark.parametrize(
    "data, match",
    [
        (b"Event Stream\x01\x00\x00\x01\x08\x00\x08\x00", "version"),
        (header(0, 0, 0)[:16], "generic"),
        (header(4, 8, 8), "colour"),
        (header(1, 8, 8)[:17], "truncated"),
        (b"Event Strexm\x02\x00\x00\x01\x08\x00\x08\x00", "signature"),
    ],
)
def test_bad_headers(tmp_path, data, match):
    f = tmp_path / "h.es"
    f.write_bytes(data)
    with pytest.raises(FormatError, match=match):
        EventStreamReader(f)
