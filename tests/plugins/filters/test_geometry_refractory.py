"""Region of interest, polarity select, bit-shift subsampling and the refractory filter."""

from __future__ import annotations

import numpy as np
import pytest

from evsort.inspection.errors import ConfigError, FormatError
from evsort.inspection.packets import Packet
from evsort.inspection.stages import StreamContext
from evsort.plugins.filters import (
    BitShiftSubsample,
    PolaritySelect,
    RefractoryFilter,
    RegionOfInterest,
)
from evsort.plugins.filters.geometry import subsampled_size


def _xy(events):
    return list(zip(events.x.tolist(), events.y.tolist()))


# --- ROI ------------------------------------------------------------------------------------


def test_rectangle_bounds_are_inclusive(ev):
    pts = [(2, 3), (5, 3), (2, 7), (5, 7), (1, 3), (6, 3), (2, 2), (2, 8), (4, 5)]
    e = ev([(i, x, y, 1) for i, (x, y) in enumerate(pts)])
    inside = RegionOfInterest(x0=2, y0=3, x1=5, y1=7).process(Packet(e, 0, 99)).events
    assert _xy(inside) == [(2, 3), (5, 3), (2, 7), (5, 7), (4, 5)]
    outside = RegionOfInterest(x0=2, y0=3, x1=5, y1=7, keep="outside").process(Packet(e, 0, 99)).events
    assert _xy(outside) == [(1, 3), (6, 3), (2, 2), (2, 8)]


def test_rectangle_clipped_at_the_sensor_and_errors(ev):
    e = ev([(0, 15, 11, 1), (1, 14, 0, 1), (2, 0, 0, 1)])
    assert _xy(RegionOfInterest(x0=14, y0=0, x1=400, y1=400).process(Packet(e, 0, 3)).events) == [(15, 11), (14, 0)]
    with pytest.raises(ConfigError, match="outside the 16x12 sensor"):
        RegionOfInterest(x0=16, y0=0, x1=20, y1=5).setup(StreamContext(16, 12))
    with pytest.raises(ConfigError, match="empty rectangle"):
        RegionOfInterest(x0=5, y0=0, x1=4, y1=5)
    with pytest.raises(ConfigError, match="all of x0, y0, x1, y1"):
        RegionOfInterest(x0=5, y0=0)
    with pytest.raises(ConfigError, match="not both"):
        RegionOfInterest(x0=0, y0=0, x1=1, y1=1, mask="m.png")
    with pytest.raises(ConfigError, match=r"roi\.keep"):
        RegionOfInterest(x0=0, y0=0, x1=1, y1=1, keep="in")


@pytest.mark.parametrize("suffix", [".npy", ".png"])
def test_mask_image(tmp_path, ev, suffix):
    img = np.zeros((12, 16), np.uint8)
    img[2:4, 5] = 255
    img[11, 15] = 1
    path = tmp_path / f"roi{suffix}"
    if suffix == ".npy":
        np.save(path, img)
    else:
        from PIL import Image

        Image.fromarray(img).save(path)
    e = ev([(0, 5, 2, 1), (1, 5, 3, 1), (2, 5, 4, 1), (3, 15, 11, 1), (4, 6, 2, 1)])
    assert _xy(RegionOfInterest(mask=str(path)).process(Packet(e, 0, 9)).events) == [(5, 2), (5, 3), (15, 11)]
    assert _xy(RegionOfInterest(mask=str(path), keep="outside").process(Packet(e, 0, 9)).events) == [(5, 4), (6, 2)]
    with pytest.raises(ConfigError, match="16x12, the sensor is 20x12"):
        RegionOfInterest(mask=str(path)).setup(StreamContext(20, 12))


def test_bad_mask_files(tmp_path):
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not a png")
    with pytest.raises(FormatError, match="not a readable image"):
        RegionOfInterest(mask=str(bad)).setup(StreamContext(16, 12))
    np.save(tmp_path / "cube.npy", np.zeros((2, 12, 16)))
    with pytest.raises(FormatError, match="2-D"):
        RegionOfInterest(mask=str(tmp_path / "cube.npy")).setup(StreamContext(16, 12))
    with pytest.raises(ConfigError, match="not found"):
        RegionOfInterest(mask=str(tmp_path / "none.png")).setup(StreamContext(16, 12))


# --- polarity -------------------------------------------------------------------------------


def test_polarity_select(ev):
    e = ev([(0, 1, 1, 1), (1, 1, 1, -1), (2, 2, 2, -1), (3, 3, 3, 1)])
    pk = Packet(e, 0, 4)
    assert PolaritySelect(keep="on").process(pk).events.t.tolist() == [0, 3]
    assert PolaritySelect(keep="off").process(pk).events.t.tolist() == [1, 2]
    assert PolaritySelect(keep="both").process(pk).events == e
    with pytest.raises(ConfigError, match="polarity.keep"):
        PolaritySelect(keep="positive")


# --- subsampling ----------------------------------------------------------------------------


def test_bit_shift_subsampling_coordinates_and_sensor_size(ev):
    e = ev([(0, 0, 0, 1), (1, 345, 259, -1), (2, 7, 9, 1), (3, 8, 8, 1)], 346, 260)
    out = BitShiftSubsample(shift=1).process(Packet(e, 0, 4)).events
    assert (out.width, out.height) == (173, 130)
    assert _xy(out) == [(0, 0), (172, 129), (3, 4), (4, 4)]
    assert out.p.tolist() == e.p.tolist() and out.t.tolist() == e.t.tolist()
    out3 = BitShiftSubsample(shift=3).process(Packet(e, 0, 4)).events
    assert (out3.width, out3.height) == (44, 33)  # ceil(346/8), ceil(260/8)
    assert _xy(out3) == [(0, 0), (43, 32), (0, 1), (1, 1)]
    out3.validate()
    assert subsampled_size(345, 259, 1) == (173, 130)
    assert subsampled_size(240, 180, 0) == (240, 180)
    assert BitShiftSubsample(shift=0).process(Packet(e, 0, 4)).events == e


def test_filters_after_subsampling_see_the_smaller_sensor(ev, tmp_path):
    from evsort.plugins.filters import SpatioTemporalFilter

    e = ev([(0, 10, 10, 1), (5, 12, 10, 1)], 346, 260)  # 2 px apart: neighbours after >> 1
    small = BitShiftSubsample(shift=1).process(Packet(e, 0, 9))
    stc = SpatioTemporalFilter(k=1)
    stc.setup(StreamContext(346, 260))  # the runner hands every stage the source's size
    assert stc.process(small).events.t.tolist() == [5]


# --- refractory -----------------------------------------------------------------------------


def test_refractory_period_boundary_and_per_pixel_state(ev):
    e = ev([(0, 1, 1, 1), (999, 1, 1, 1), (1000, 1, 1, -1), (1001, 2, 1, 1), (1500, 2, 1, 1), (2000, 1, 1, 1)])
    out = RefractoryFilter(period_us=1000).process(Packet(e, 0, 3000)).events
    # 999 µs after is dropped, exactly 1000 µs after passes; polarity shares the period
    assert out.t.tolist() == [0, 1000, 1001, 2000]


def test_refractory_restart_on_any_silences_bursts(ev):
    e = ev([(0, 1, 1, 1), (600, 1, 1, 1), (1200, 1, 1, 1), (1800, 1, 1, 1), (3000, 1, 1, 1)])
    kept = RefractoryFilter(period_us=1000).process(Packet(e, 0, 4000)).events.t.tolist()
    assert kept == [0, 1200, 3000]
    burst = RefractoryFilter(period_us=1000, restart_on="any").process(Packet(e, 0, 4000)).events.t.tolist()
    assert burst == [0, 3000]


def test_refractory_across_packets_and_reset(ev, run_stage):
    e = ev([(0, 1, 1, 1), (500, 1, 1, 1), (1000, 1, 1, 1), (1100, 1, 1, 1)])
    st = RefractoryFilter(period_us=1000)
    assert run_stage(st, e, cuts=(1, 2, 3)).t.tolist() == [0, 1000]
    st.reset()
    assert st.process(Packet(e[3:], 1100, 1101)).events.t.tolist() == [1100]
    with pytest.raises(ConfigError, match="refractory.period_us"):
        RefractoryFilter(period_us=0)
