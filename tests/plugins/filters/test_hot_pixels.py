"""Hot-pixel mask model (load/save/merge/edit/image) and the hot_pixels stage."""

from __future__ import annotations

import json

import numpy as np
import pytest

from evsort.inspection.errors import ConfigError, FormatError
from evsort.inspection.packets import Packet
from evsort.inspection.stages import StreamContext
from evsort.plugins.filters import HotPixelFilter, HotPixelMask


def test_round_trip_keeps_pixels_rates_and_provenance(tmp_path):
    m = HotPixelMask(346, 260, [[3, 4], [345, 259], [3, 4], [0, 0]], rates_hz=[120.0, 900.5, 150.0, np.nan],
                     camera_serial="DAVIS346_00000002", method="test")
    assert len(m) == 3  # the duplicate [3, 4] merged, keeping its higher rate
    path = m.save(tmp_path / "mask.json")
    d = json.loads(path.read_text())
    assert d["width"] == 346 and d["height"] == 260 and d["camera_serial"] == "DAVIS346_00000002"
    assert d["pixels"] == [[0, 0], [3, 4], [345, 259]]
    assert d["rates_hz"] == [None, 150.0, 900.5]
    assert d["method"] == "test" and d["created"].endswith("Z")
    back = HotPixelMask.load(path)
    assert back == m and back.camera_serial == m.camera_serial and back.created == m.created
    np.testing.assert_array_equal(back.rates_hz, m.rates_hz)


def test_minimal_file_and_image_views(tmp_path):
    p = tmp_path / "m.json"
    p.write_text('{"width": 4, "height": 3, "pixels": [[1, 2], [3, 0]]}')
    m = HotPixelMask.load(p)
    img = m.as_image()
    assert img.shape == (3, 4) and img.sum() == 2 and img[2, 1] and img[0, 3]
    assert (1, 2) in m and (2, 1) not in m and (9, 9) not in m
    assert HotPixelMask.from_image(img) == m
    assert m.flat_indices.tolist() == [3, 9]


def test_merge_add_remove(tmp_path):
    a = HotPixelMask(10, 10, [[1, 1], [2, 2]], rates_hz=[10, 20], method="a")
    b = HotPixelMask(10, 10, [[2, 2], [3, 3]], rates_hz=[50, 30], method="b")
    u = a.merge(b)
    assert u.pixels.tolist() == [[1, 1], [2, 2], [3, 3]]
    assert u.rates_hz.tolist() == [10, 50, 30]
    assert "a" in u.method and "b" in u.method
    assert len(a) == 2  # merge makes a new mask
    a.add([[9, 9]]).remove([[1, 1], [5, 5]])
    assert a.pixels.tolist() == [[2, 2], [9, 9]]
    with pytest.raises(ConfigError, match="outside the 10x10 sensor"):
        a.add([[10, 0]])
    with pytest.raises(ConfigError, match="cannot merge a 12x10 hot-pixel mask into a 10x10 one"):
        a.merge(HotPixelMask(12, 10))
    with pytest.raises(ConfigError, match="cameras"):
        HotPixelMask(10, 10, camera_serial="A").merge(HotPixelMask(10, 10, camera_serial="B"))


@pytest.mark.parametrize(
    "text, match, line",
    [
        ('{"width": 4,\n "height": 3,\n "pixels": [[1, 2],\n}', "not valid JSON", 4),
        ('{"width": 4, "pixels": []}', "lacks height", None),
        ('[1, 2]', "JSON object", None),
        ('{"width": 4, "height": 3, "pixels": [[1, 2, 3]]}', "bad hot-pixel mask field", None),
        ('{"width": 4, "height": 3, "pixels": [[4, 0]]}', "outside the 4x3 sensor", None),
        ('{"width": 4, "height": 3, "pixels": [[1, 1]], "rates_hz": [1, 2]}', "1 pixels but 2 rates", None),
    ],
)
def test_malformed_files_raise_format_error(tmp_path, text, match, line):
    p = tmp_path / "bad.json"
    p.write_text(text)
    with pytest.raises(FormatError, match=match) as err:
        HotPixelMask.load(p)
    assert str(p) in str(err.value)
    assert err.value.line == line


def test_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        HotPixelMask.load(tmp_path / "nope.json")


def test_stage_drops_exactly_the_hot_pixels_events(tmp_path, ev):
    path = HotPixelMask(16, 12, [[3, 3], [15, 11]]).save(tmp_path / "m.json")
    e = ev([(0, 3, 3, 1), (1, 3, 4, 1), (2, 15, 11, -1), (3, 4, 3, 1), (4, 3, 3, -1), (5, 0, 0, 1)])
    st = HotPixelFilter(mask=str(path))
    st.setup(StreamContext(16, 12))
    out = st.process(Packet(e, 0, 10))
    assert out.events.t.tolist() == [1, 3, 5]
    assert (out.t_start, out.t_end) == (0, 10)
    # inline pixels add to the file's
    st = HotPixelFilter(mask=str(path), pixels=[[0, 0]])
    assert st.process(Packet(e, 0, 10)).events.t.tolist() == [1, 3]
    assert len(st.mask) == 3


def test_stage_with_a_given_mask_and_without_any(ev):
    e = ev([(0, 3, 3, 1), (1, 5, 5, 1)])
    st = HotPixelFilter()
    assert len(st.process(Packet(e, 0, 2)).events) == 2
    st.set_mask(HotPixelMask(16, 12, [[5, 5]]))
    assert st.process(Packet(e, 0, 2)).events.t.tolist() == [0]


def test_sensor_size_mismatch_is_a_config_error(tmp_path, ev):
    path = HotPixelMask(346, 260, [[1, 1]]).save(tmp_path / "m.json")
    st = HotPixelFilter(mask=str(path))
    with pytest.raises(ConfigError, match=r"346x260 sensor, the stream is 240x180"):
        st.setup(StreamContext(240, 180))
    with pytest.raises(ConfigError, match="346x260"):
        HotPixelFilter(mask=str(path)).process(Packet(ev([(0, 1, 1, 1)]), 0, 1))
    with pytest.raises(ConfigError, match=r"hot_pixels\.pixels"):
        HotPixelFilter(pixels=[[20, 1]]).setup(StreamContext(16, 12))
