"""UZH/RPG text reader: real excerpts, exact decimal rounding, comments, bad lines."""

from __future__ import annotations

from decimal import ROUND_HALF_UP, Decimal

import numpy as np
import pytest

from evsort.inspection.errors import FormatError
from evsort.inspection.io import detect_format, open_recording
from evsort.inspection.io import text as text_mod
from evsort.inspection.io.text import RpgTextReader


def _decimal_us(s: str) -> int:
    return int((Decimal(s) * 1_000_000).quantize(Decimal(1), rounding=ROUND_HALF_UP))


@pytest.mark.real_data
@pytest.mark.parametrize(
    "rel", ["rpg_txt/davis240c_shapes_rotation_30k_events.txt", "rpg_txt/davis240c_boxes_rotation_30k_events.txt"]
)
def test_real_excerpts(real, rel):
    path = real(rel)
    assert detect_format(path) == "rpg-text"
    with open_recording(path) as r:
        ev = r.read_all().events
        # no size in the format: largest coordinate + 1 gives the DAVIS240C's 240x180 here
        assert (r.width, r.height) == (240, 180)
    assert len(ev) == 30000
    lines = path.read_text().split()
    t_text, x_text, p_text = lines[0::4], lines[1::4], lines[3::4]
    assert ev.t.tolist() == [_decimal_us(s) for s in t_text]
    assert ev.x.tolist() == [int(s) for s in x_text]
    assert ev.p.tolist() == [1 if s == "1" else -1 for s in p_text]


def test_rounding_is_exact_half_up(tmp_path):
    f = tmp_path / "events.txt"
    stamps = ["0.0000004999", "0.0000005", "1e-6", "1", "2.5", "3.0000015e0", "4.3499039001E1", "49.006624999", "+50"]
    f.write_text("".join(f"{s} 1 2 1\n" for s in stamps))
    ev = RpgTextReader(f, width=10, height=10).read_all().events
    assert ev.t.tolist() == [0, 1, 1, 1000000, 2500000, 3000002, 43499039, 49006625, 50000000]
    assert ev.t.tolist() == [_decimal_us(s) for s in stamps]


def test_comments_blank_lines_crlf_tabs_and_commas(tmp_path):
    f = tmp_path / "e.txt"
    f.write_bytes(
        b"# t x y p\r\n\r\n0.000001 3 4 1\r\n  # inner comment\n0.000002\t5\t6\t0\n0.000003,7,8,1.0\n0.000004 9 1 -1"
    )
    r = RpgTextReader(f)
    ev = r.read_all().events
    assert (r.width, r.height) == (10, 9)
    assert ev.t.tolist() == [1, 2, 3, 4]
    assert ev.x.tolist() == [3, 5, 7, 9] and ev.y.tolist() == [4, 6, 8, 1]
    assert ev.p.tolist() == [1, -1, 1, -1]


def test_sensor_size_option_and_time_unit(tmp_path):
    f = tmp_path / "e.txt"
    f.write_text("1500 1 1 1\n2500 2 2 0\n")
    r = RpgTextReader(f, width=346, height=260, time_unit="us")
    assert (r.width, r.height) == (346, 260)
    assert r.read_all().events.t.tolist() == [1500, 2500]
    assert RpgTextReader(f, time_unit="ms").read_all().events.t.tolist() == [1500000, 2500000]


@pytest.mark.parametrize(
    "line, reason",
    [("0.1 2 3", "4 fields"), ("0.1 2 3 1 7", "4 fields"), ("abc 2 3 1", "not a number"), ("0.1 2 y 1", "not a number"),
     ("0.1 70000 3 1", "out of range"), ("0.1 2 3 2", "out of range"), ("-0.1 2 3 1", "out of range")],
)
def test_bad_line_reports_its_number(tmp_path, line, reason):
    f = tmp_path / "bad.txt"
    f.write_text("# header\n0.0 1 1 1\n\n" + line + "\n0.2 1 1 1\n")
    with pytest.raises(FormatError) as e:
        RpgTextReader(f, width=10, height=10).read_all()
    assert e.value.line == 4 and reason in e.value.reason


def test_time_going_back_names_the_line_despite_comments(tmp_path):
    f = tmp_path / "back.txt"
    f.write_text("0.000010 1 1 1\n# c\n# c\n0.000020 1 1 1\n0.000015 1 1 1\n")
    with pytest.raises(FormatError) as e:
        RpgTextReader(f, width=4, height=4).read_all()
    assert e.value.line == 5
    r = RpgTextReader(f, width=4, height=4, repair=True)
    assert r.read_all().events.t.tolist() == [10, 20]


def test_blocks_and_chunks_do_not_split_lines(tmp_path, monkeypatch):
    rng = np.random.default_rng(1)
    n = 5000
    t = np.sort(rng.integers(0, 10**9, n))
    x, y, p = rng.integers(0, 240, n), rng.integers(0, 180, n), rng.integers(0, 2, n)
    f = tmp_path / "many.txt"
    f.write_text("".join(f"{a / 1e6:.6f} {b} {c} {d}\n" for a, b, c, d in zip(t, x, y, p)))
    monkeypatch.setattr(text_mod, "BLOCK_BYTES", 997)
    r = RpgTextReader(f, width=240, height=180, chunk_events=333)
    chunks = list(r.chunks())
    assert max(len(c.events) for c in chunks) <= 333
    ev = r.read_all().events
    assert (
        ev.t.tolist() == t.tolist() and ev.x.tolist() == x.tolist() and ev.p.tolist() == np.where(p > 0, 1, -1).tolist()
    )


def test_binary_garbage_is_an_error(tmp_path):
    f = tmp_path / "garbage.txt"
    f.write_bytes(bytes(range(256)) * 10)
    with pytest.raises(FormatError):
        open_recording(f).read_all()


def test_column_name_line(tmp_path):
    f = tmp_path / "named.csv"
    f.write_text("# exported\ntimestamp,x,y,polarity\n0.000001,1,2,1\n0.000002,3,4,0\n")
    assert detect_format(f) == "rpg-text"
    ev = open_recording(f).read_all().events
    assert ev.t.tolist() == [1, 2] and ev.x.tolist() == [1, 3]
    g = tmp_path / "other.csv"
    g.write_text("x,y,t,p\n1,2,0.1,1\n")
    with pytest.raises(FormatError, match="only the order t x y p") as e:
        RpgTextReader(g)
    assert e.value.line == 1
    h = tmp_path / "back.txt"
    h.write_text("t[s] x y p\n0.000002 1 1 1\n0.000001 1 1 1\n")
    with pytest.raises(FormatError) as e:
        RpgTextReader(h, width=4, height=4).read_all()
    assert e.value.line == 3
