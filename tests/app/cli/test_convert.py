"""``evsort convert``: lossless round trips, time windows, --repair, errors midway, refusals.

In-process tests use the test-only ``evtest`` format (``conftest.py``) as the
input, whose faults can be placed exactly; every registered writer is then a
target. Subprocess tests convert between the real formats.
"""

from __future__ import annotations

import numpy as np
import pytest

from evsort.app.cli.convert import convert_file
from evsort.app.cli.main import main
from evsort.inspection.events import Events
from evsort.inspection.io import WRITERS, open_recording
from evsort.inspection.synthetic_recording import readable_writers

# writer names whose files a registered reader claims
ROUND_TRIP = sorted(readable_writers())


def _read(path, fmt=None):
    with open_recording(path, fmt) as r:
        return r.read_all()


def _ext(fmt):
    return WRITERS[fmt].extensions[0]


def _assert_same_events(got: Events, want: Events, t_tol: int = 0):
    assert len(got) == len(want)
    assert got.sensor_size == want.sensor_size
    assert np.array_equal(got.x, want.x) and np.array_equal(got.y, want.y) and np.array_equal(got.p, want.p)
    assert np.abs(got.t - want.t).max(initial=0) <= t_tol


def test_round_trip_carries_triggers_and_prints_a_summary(make_evtest, evtest, tmp_path, capsys):
    ev = evtest.make_events(5000)
    src = make_evtest(ev=ev, triggers=[2000, 3000])
    dst = tmp_path / "out.evtest"
    assert main(["convert", str(src), str(dst)]) == 0
    out = capsys.readouterr()
    assert out.err == ""
    assert "5,000 events written" in out.out and "carried: triggers 2" in out.out
    back = _read(dst)
    _assert_same_events(back.events, ev)
    assert list(back.triggers.t) == [2000, 3000]


def test_time_window_is_relative_to_the_first_event(make_evtest, evtest, tmp_path, capsys):
    ev = evtest.make_events(5000)
    src = make_evtest(ev=ev, triggers=[int(ev.t[0]) + 5, int(ev.t[0]) + 20_000])
    dst = tmp_path / "cut.evtest"
    assert main(["convert", str(src), str(dst), "--from-s", "0.01", "--to-s", "0.03", "--quiet"]) == 0
    assert capsys.readouterr().out == ""
    t0 = int(ev.t[0])
    want = ev.time_slice(t0 + 10_000, t0 + 30_000)
    back = _read(dst)
    _assert_same_events(back.events, want)
    assert list(back.triggers.t) == [t0 + 20_000]


@pytest.mark.parametrize("args", [["--from-s", "-1"], ["--from-s", "2", "--to-s", "1"], ["--to-s", "nan"]])
def test_bad_window_is_a_config_error(make_evtest, tmp_path, capsys, args):
    assert main(["convert", str(make_evtest()), str(tmp_path / "o.evtest"), *args]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith("evsort: error: --")
    assert not (tmp_path / "o.evtest").exists()


def test_repair_drops_and_reports(make_evtest, evtest, tmp_path, capsys):
    ev = evtest.make_events(3000)
    y = ev.y.copy()
    y[[10, 20, 30]] = 48
    src = make_evtest(ev=Events(ev.t, ev.x, y, ev.p, 64, 48))
    dst = tmp_path / "fixed.evtest"
    assert main(["convert", str(src), str(dst)]) == 2
    cap = capsys.readouterr()
    (line,) = cap.err.strip().splitlines()
    assert line.startswith(
        f"evsort: error: {src}: byte {evtest.HEADER + 10 * evtest.RECORD.itemsize}: pixel outside the sensor"
    )
    assert "use --repair" in line
    assert main(["convert", "--repair", str(src), str(dst)]) == 0
    assert "dropped by --repair: 3 events (3 pixel outside the sensor)" in capsys.readouterr().out
    keep = np.ones(3000, bool)
    keep[[10, 20, 30]] = False
    _assert_same_events(_read(dst).events, ev[keep])


@pytest.mark.parametrize("fmt", ["evtest", *ROUND_TRIP])
def test_input_error_midway_leaves_a_readable_output(make_evtest, evtest, tmp_path, capsys, fmt):
    """The writer is closed properly: the output holds every chunk before the bad one."""
    ev = evtest.make_events(5000, w=64, h=48)
    src = make_evtest(ev=ev)
    src.write_bytes(src.read_bytes()[:-5])  # the last record is cut: the 5th chunk fails
    dst = tmp_path / f"partial{_ext(fmt) if fmt != 'evtest' else '.evtest'}"
    assert main(["convert", str(src), str(dst), "--format", fmt]) == 2
    cap = capsys.readouterr()
    (line,) = cap.err.strip().splitlines()
    assert line.startswith(f"evsort: error: {src}: byte ") and "truncated" in line
    assert "4,000 events written" in cap.out and "stopped at an input error" in cap.out
    _assert_same_events(_read(dst).events, ev[:4000], t_tol=1)


def test_refuses_to_overwrite_the_input(make_evtest, tmp_path, capsys, monkeypatch):
    src = make_evtest()
    before = src.read_bytes()
    monkeypatch.chdir(tmp_path)
    for target in (str(src), "rec.evtest", f"../{tmp_path.name}/rec.evtest"):
        assert main(["convert", str(src), target]) == 2
        (line,) = capsys.readouterr().err.strip().splitlines()
        assert "is the input file" in line
    (tmp_path / "link.evtest").symlink_to(src)
    assert main(["convert", str(src), "link.evtest"]) == 2
    assert "is the input file" in capsys.readouterr().err
    assert src.read_bytes() == before


def test_unwritable_targets(make_evtest, tmp_path, capsys):
    src = make_evtest()
    assert main(["convert", str(src), str(tmp_path / "out.unknownext")]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "cannot write files ending in '.unknownext'" in line and "evtest" in line
    assert main(["convert", str(src), str(tmp_path / "no" / "such" / "dir.evtest")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["convert", str(src), str(tmp_path / "o.evtest"), "--format", "nosuchformat"]) == 2
    assert "no writer for format 'nosuchformat'" in capsys.readouterr().err
    assert main(["convert", str(tmp_path / "missing.evtest"), str(tmp_path / "o.evtest")]) == 2
    assert "no such file" in capsys.readouterr().err


@pytest.mark.parametrize("fmt", ROUND_TRIP)
def test_side_streams_not_stored_are_reported(make_evtest, evtest, tmp_path, capsys, fmt):
    src = make_evtest(triggers=[1500, 1600, 1700])
    dst = tmp_path / f"o{_ext(fmt)}"
    assert main(["convert", str(src), str(dst)]) == 0
    out = capsys.readouterr().out
    if "triggers" in WRITERS[fmt].streams:
        assert "carried: triggers 3" in out
        assert len(_read(dst).triggers) == 3
    else:
        assert f"not carried (the {fmt} writer does not store them): triggers 3" in out


def test_progress_bar_path_gives_the_same_result(make_evtest, evtest, tmp_path):
    ev = evtest.make_events(5000)
    src = make_evtest(ev=ev)
    report = convert_file(src, tmp_path / "p.evtest", show_progress=True)
    assert report.events == 5000
    _assert_same_events(_read(tmp_path / "p.evtest").events, ev)


# real formats, in a fresh process ------------------------------------------------------
def _pairs():
    if not ROUND_TRIP:
        return []
    first = ROUND_TRIP[0]
    pairs = {(src, first) for src in ROUND_TRIP} | {(first, dst) for dst in ROUND_TRIP}
    return sorted(pairs)


@pytest.mark.parametrize("src_fmt, dst_fmt", _pairs())
def test_convert_between_real_formats_is_lossless(src_fmt, dst_fmt, tmp_path, cli):
    from evsort.inspection.synthetic_recording import synthetic_chunks, write_synthetic

    src = tmp_path / f"in{_ext(src_fmt)}"
    dst = tmp_path / f"out{_ext(dst_fmt)}"
    if src.name == dst.name:
        dst = tmp_path / f"out2{_ext(dst_fmt)}"
    write_synthetic(src, 40_000, src_fmt, width=346, height=260, seed=9, chunk_events=15_000)
    want = Events.concatenate(list(synthetic_chunks(40_000, 346, 260, seed=9, chunk_events=15_000)))
    res = cli("convert", src, dst)
    assert res.returncode == 0, res.stderr
    assert res.stderr == "" and "40,000 events written" in res.stdout
    _assert_same_events(_read(dst).events, want, t_tol=1)


# every real format into every writer, in-process ---------------------------------------
def _smallest_real_per_format():
    from pathlib import Path

    from evsort.inspection.errors import EvsortError
    from evsort.inspection.io import detect_format

    real = Path(__file__).resolve().parents[3].parent / "shared" / "data" / "real"
    if not real.is_dir():
        return []
    best: dict[str, Path] = {}
    for p in sorted(real.rglob("*")):
        if not p.is_file() or p.name.endswith((".md", "_calib.txt", "_labels.csv")):
            continue
        try:
            fmt = detect_format(p)
        except EvsortError:
            continue
        if fmt not in best or p.stat().st_size < best[fmt].stat().st_size:
            best[fmt] = p
    return sorted(best.items())


REAL_SOURCES = _smallest_real_per_format()


@pytest.mark.real_data
@pytest.mark.parametrize("dst_fmt", ROUND_TRIP)
@pytest.mark.parametrize("src_fmt, src", REAL_SOURCES, ids=[f for f, _ in REAL_SOURCES])
def test_every_real_format_converts_losslessly(src_fmt, src, dst_fmt, tmp_path):
    """Events identical after conversion; frames/IMU/triggers kept where the writer stores them."""
    from evsort.inspection.errors import EvsortError

    dst = tmp_path / f"out{_ext(dst_fmt)}"
    try:
        report = convert_file(src, dst, out_format=dst_fmt)
    except EvsortError as e:
        # a writer may refuse what its format cannot hold (e.g. a sensor too large); it must say so
        assert str(e).startswith(str(dst)), e
        pytest.skip(f"{dst_fmt} cannot hold {src.name}: {e}")
    want = _read(src)
    got = _read(dst)
    _assert_same_events(got.events, want.events)
    assert report.events == len(want.events)
    for k in ("frames", "imu", "triggers"):
        n = len(getattr(want, k) or ())
        if k in WRITERS[dst_fmt].streams:
            assert len(getattr(got, k) or ()) == n == report.carried[k], k
        else:
            assert report.not_carried[k] == n, k
