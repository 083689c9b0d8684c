"""``evsort info``: figures equal to what numpy computes, JSON keys scripts rely on, bad files.

In-process tests use the test-only ``evtest`` format (``conftest.py``); the
subprocess tests run the real command on files written by every registered
writer, so they grow as formats land.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from evsort.app.cli.main import main
from evsort.inspection.events import Events
from evsort.inspection.io import READERS, WRITERS
from evsort.inspection.synthetic_recording import readable_writers

REQUIRED_KEYS = {"path", "format", "width", "height", "events", "duration_us", "streams"}
DOCUMENTED_KEYS = REQUIRED_KEYS | {
    "on_fraction",
    "mean_rate_hz",
    "peak_rate_hz",
    "t_start_us",
    "t_end_us",
    "metadata",
    "repaired",
}

# writer names whose files a registered reader claims (the npz writer's files read as "numpy")
ROUND_TRIP_WRITERS = sorted(readable_writers())


def _has_magic(writer: str) -> bool:
    ext = WRITERS[writer].extensions[0]
    return all(r.has_magic for r in READERS.values() if ext in r.extensions)


def _json_lines(out: str) -> list[dict]:
    return [json.loads(line) for line in out.splitlines() if line.strip()]


def _peak_per_bin(t: np.ndarray, bin_us: int) -> int:
    b = t // bin_us
    return int(np.bincount(b - b[0]).max())


def test_json_figures_match_numpy(make_evtest, evtest, capsys):
    ev = evtest.make_events(5000)
    path = make_evtest(ev=ev, triggers=[1500, 2000, 40000])
    assert main(["info", "--json", str(path)]) == 0
    (d,) = _json_lines(capsys.readouterr().out)
    assert DOCUMENTED_KEYS <= d.keys()
    assert d["path"] == str(path) and d["format"] == "evtest"
    assert (d["width"], d["height"], d["events"]) == (64, 48, 5000)
    assert d["t_start_us"] == int(ev.t[0]) and d["t_end_us"] == int(ev.t[-1])
    assert d["duration_us"] == int(ev.t[-1] - ev.t[0])
    n_on = int(np.count_nonzero(ev.p > 0))
    assert d["on_events"] == n_on and d["off_events"] == 5000 - n_on
    assert d["on_fraction"] == pytest.approx(n_on / 5000)
    assert d["mean_rate_hz"] == pytest.approx(5000 / (ev.t[-1] - ev.t[0]) * 1e6)
    assert d["peak_rate_hz"] == pytest.approx(_peak_per_bin(ev.t, 1000) * 1000.0)
    assert d["peak_rate_hz_by_bin_us"]["10000"] == pytest.approx(_peak_per_bin(ev.t, 10_000) * 100.0)
    assert d["streams"] == {"events": 5000, "frames": 0, "imu": 0, "triggers": 3}
    assert d["metadata"] == {"maker": "tests"} and d["repaired"] == {}


def test_table_output_names_the_figures(make_evtest, capsys):
    path = make_evtest()
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    for word in ("evtest", "64 × 48", "5,000", "ON / OFF", "peak rate", "maker"):
        assert word in out


def test_bad_file_among_good_ones_is_reported_and_the_rest_go_on(make_evtest, tmp_path, capsys):
    good1, good2 = make_evtest("a.evtest"), make_evtest("b.evtest")
    bad = tmp_path / "bad.evtest"
    bad.write_bytes(b"NOTMAGIC" + bytes(40))
    assert main(["info", "--json", str(good1), str(bad), str(tmp_path / "missing.evtest"), str(good2)]) == 2
    cap = capsys.readouterr()
    assert [d["path"] for d in _json_lines(cap.out)] == [str(good1), str(good2)]
    err = cap.err.strip().splitlines()
    assert len(err) == 2
    assert err[0].startswith(f"evsort: error: {bad}: byte 0:")
    assert err[1] == f"evsort: error: {tmp_path / 'missing.evtest'}: no such file"


def test_bad_events_name_the_byte_and_repair_counts_them(make_evtest, evtest, tmp_path, capsys):
    ev = evtest.make_events(3000)
    x = ev.x.copy()
    x[1234] = 64  # outside a 64-pixel-wide sensor
    t = ev.t.copy()
    t[2500] = t[2499] - 5  # back in time
    path = make_evtest(ev=Events(t, x, ev.y, ev.p, 64, 48))
    assert main(["info", "--json", str(path)]) == 2
    cap = capsys.readouterr()
    (line,) = cap.err.strip().splitlines()
    offset = evtest.HEADER + 1234 * evtest.RECORD.itemsize
    assert line.startswith(f"evsort: error: {path}: byte {offset}: pixel outside the sensor")
    assert cap.out == ""

    assert main(["info", "--json", "--repair", str(path)]) == 0
    (d,) = _json_lines(capsys.readouterr().out)
    assert d["events"] == 2998
    assert d["repaired"] == {"pixel outside the sensor": 1, "timestamp goes backwards": 1}


def test_truncated_record_points_at_its_offset(make_evtest, evtest, capsys):
    path = make_evtest()
    data = path.read_bytes()
    path.write_bytes(data[:-5])
    assert main(["info", str(path)]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert (
        line
        == f"evsort: error: {path}: byte {len(data) - evtest.RECORD.itemsize}: "
        "file ends inside an event record (truncated)"
    )


# the real command, in a fresh process --------------------------------------------------
@pytest.mark.parametrize(
    "make_bad, reason",
    [
        (lambda p: p / "does_not_exist.aedat4", "no such file"),
        (lambda p: p, "is a directory"),
        (lambda p: _write(p / "empty.raw", b""), "empty"),
        (
            lambda p: _write(
                p / "noise.bin4", np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes()
            ),
            "unrecognised format",
        ),
        (lambda p: _write(p / "noise.xyz", b"\x00\x01hello"), "unrecognised format"),
    ],
    ids=["missing", "directory", "empty", "random-bytes", "unknown-extension"],
)
def test_bad_paths_give_one_error_line_and_exit_2(tmp_path, cli, make_bad, reason):
    path = make_bad(tmp_path)
    res = cli("info", path)
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr
    (line,) = res.stderr.strip().splitlines()
    assert line.startswith(f"evsort: error: {path}:") and reason in line


def _write(path, data: bytes):
    path.write_bytes(data)
    return path


@pytest.mark.parametrize("fmt", ROUND_TRIP_WRITERS)
def test_info_json_on_every_writable_format(fmt, tmp_path, cli):
    from evsort.inspection.synthetic_recording import synthetic_chunks, write_synthetic

    path = tmp_path / f"rec{WRITERS[fmt].extensions[0]}"
    write_synthetic(path, 20_000, fmt, width=320, height=240, seed=3, chunk_events=7000)
    ev = Events.concatenate(list(synthetic_chunks(20_000, 320, 240, seed=3, chunk_events=7000)))
    res = cli("info", "--json", path)
    assert res.returncode == 0, res.stderr
    (d,) = _json_lines(res.stdout)
    assert REQUIRED_KEYS <= d.keys()
    assert d["format"] in READERS
    assert (d["width"], d["height"], d["events"]) == (320, 240, 20_000)
    assert d["streams"]["events"] == 20_000
    assert d["on_events"] == int(np.count_nonzero(ev.p > 0))
    # formats that store time coarser than 1 µs may round the ends
    assert abs(d["duration_us"] - ev.duration_us) <= 2


@pytest.mark.parametrize("fmt", [f for f in ROUND_TRIP_WRITERS if _has_magic(f)])
def test_wrong_magic_is_an_error_line(fmt, tmp_path, cli):
    from evsort.inspection.synthetic_recording import write_synthetic

    path = tmp_path / f"rec{WRITERS[fmt].extensions[0]}"
    write_synthetic(path, 2000, fmt, width=64, height=48)
    data = bytearray(path.read_bytes())
    data[:8] = b"GARBAGE!"
    path.write_bytes(bytes(data))
    res = cli("info", path)
    assert res.returncode == 2 and "Traceback" not in res.stderr
    (line,) = res.stderr.strip().splitlines()
    assert line.startswith(f"evsort: error: {path}:")


@pytest.mark.parametrize("fmt", ROUND_TRIP_WRITERS)
def test_truncated_file_of_every_writable_format(fmt, tmp_path, cli):
    """Cut inside the data: either an error line (exit 2) or the events before the cut, never a crash."""
    from evsort.inspection.synthetic_recording import write_synthetic

    path = tmp_path / f"rec{WRITERS[fmt].extensions[0]}"
    write_synthetic(path, 30_000, fmt, width=64, height=48)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) * 2 // 3 + 1])
    res = cli("info", "--json", path)
    assert "Traceback" not in res.stderr
    if res.returncode == 2:
        (line,) = res.stderr.strip().splitlines()
        assert line.startswith(f"evsort: error: {path}:")
    else:
        assert res.returncode == 0, res.stderr
        (d,) = _json_lines(res.stdout)
        assert d["events"] < 30_000


@pytest.mark.parametrize("fmt", ROUND_TRIP_WRITERS)
@pytest.mark.parametrize("fault", ["outside", "backwards"])
def test_bad_events_of_every_writable_format(fmt, fault, tmp_path, cli):
    """A file holding an event outside the sensor or back in time: exit 2 naming it; --repair drops it."""
    from evsort.inspection.errors import EvsortError
    from evsort.inspection.io import open_writer
    from evsort.inspection.synthetic_recording import synthetic_chunks

    ev = next(synthetic_chunks(5000, 64, 48, seed=5))
    x, t = ev.x.copy(), ev.t.copy()
    if fault == "outside":
        x[2000] = 100
    else:
        t[2000] = t[1999] - 50
    path = tmp_path / f"rec{WRITERS[fmt].extensions[0]}"
    try:
        with open_writer(path, 64, 48, fmt) as w:
            w.write(Events(t, x, ev.y, ev.p, 64, 48))
    except EvsortError:
        pytest.skip(f"the {fmt} writer refuses such events")
    except (ValueError, OverflowError):
        pytest.skip(f"the {fmt} writer cannot store such events")
    res = cli("info", "--json", path)
    assert "Traceback" not in res.stderr
    if res.returncode == 0 and fault == "outside" and _json_lines(res.stdout)[0]["width"] > 100:
        pytest.skip(f"{fmt} stores no sensor size; the reader widened it to fit the data")
    assert res.returncode == 2, res.stdout
    (line,) = res.stderr.strip().splitlines()
    assert line.startswith(f"evsort: error: {path}:")
    assert ("outside the sensor" if fault == "outside" else "backwards") in line
    fixed = cli("info", "--json", "--repair", path)
    assert fixed.returncode == 0, fixed.stderr
    (d,) = _json_lines(fixed.stdout)
    assert d["events"] == 4999 and sum(d["repaired"].values()) == 1


# real samples, corrupted, all in one run of the command ---------------------------------
def _real_claimed():
    from pathlib import Path

    real = Path(__file__).resolve().parents[3].parent / "shared" / "data" / "real"
    if not real.is_dir():
        return []
    claimed = {e for r in READERS.values() for e in r.extensions}
    return [
        p
        for p in sorted(real.rglob("*"))
        if p.is_file() and p.name.endswith(tuple(claimed)) and not p.name.endswith(("_calib.txt", "_labels.csv"))
    ]


@pytest.mark.real_data
def test_corrupted_real_samples_each_give_one_error_line(tmp_path, cli):
    """Every real sample, cut inside a record or with its first bytes replaced: one error line each, exit 2."""
    sources = _real_claimed()
    if not sources:
        pytest.skip("../shared/data/real absent")
    bad = []
    for i, src in enumerate(sources):
        data = src.read_bytes()
        d = tmp_path / f"{i:02d}"
        d.mkdir()
        magic = d / f"magic_{src.name}"
        magic.write_bytes(b"\x00GARBAGE\xff\xfe" + data[10:])
        bad.append(magic)
        cut = d / f"cut_{src.name}"
        cut.write_bytes(data[: len(data) // 3 + 3])
        bad.append(cut)
    res = cli("info", "--json", *bad)
    assert res.returncode == 2
    assert "Traceback" not in res.stderr
    lines = res.stderr.strip().splitlines()
    assert all(ln.startswith("evsort: error: ") for ln in lines), lines
    # every wrong-magic file is refused; a cut file is refused or yields its events before the cut
    for p in bad:
        if p.name.startswith("magic_"):
            assert any(ln.startswith(f"evsort: error: {p}:") for ln in lines), f"{p.name} was not refused"
    reported = {d["path"] for d in _json_lines(res.stdout)}
    assert len(lines) + len(reported) == len(bad), lines
    assert not any(p.startswith(str(tmp_path)) and "magic_" in p for p in reported)


@pytest.mark.parametrize("enc", [e for e in ("evt2", "evt3") if e in READERS])
def test_prophesee_event_outside_the_sensor(enc, tmp_path, cli):
    """RAW files with an event beyond the header's geometry: exit 2 naming the byte; --repair drops it."""
    from evsort.inspection.events import Events
    from evsort.inspection.io.raw_writer import write_raw
    n = 4000
    t = np.arange(n, dtype=np.int64) * 3 + 100
    x = (np.arange(n) % 600).astype(np.uint16)
    y = (np.arange(n) % 400).astype(np.uint16)
    p = np.where(np.arange(n) % 3, 1, -1).astype(np.int8)
    x[1500] = 700  # the header says 640 wide
    path = tmp_path / f"out_{enc}.raw"
    write_raw(path, enc, Events(t, x, y, p, 640, 480))
    res = cli("info", "--json", path)
    assert res.returncode == 2 and "Traceback" not in res.stderr
    (line,) = res.stderr.strip().splitlines()
    assert line.startswith(f"evsort: error: {path}: byte ") and "outside the sensor" in line
    fixed = cli("info", "--json", "--repair", path)
    assert fixed.returncode == 0, fixed.stderr
    (d,) = _json_lines(fixed.stdout)
    assert d["events"] == n - 1 and d["repaired"] == {"pixel outside the sensor": 1}


_PLAIN_PROBE = """
import contextlib, io, json, sys
from pathlib import Path
from evsort.app.cli.main import main
with contextlib.redirect_stdout(io.StringIO()) as out:
    rc = main(["info", "--json", {path!r}])
numba = "numba" in sys.modules
from evsort.app.cli.info import inspect_file
compiled = json.loads(json.dumps(inspect_file(Path({path!r}))))
print(json.dumps({{"rc": rc, "numba": numba, "plain": json.loads(out.getvalue()), "compiled": compiled}}))
"""


@pytest.mark.parametrize("scene", ["freefall", "conveyor"])
def test_info_on_a_demo_recording_imports_no_numba_and_prints_what_the_compiled_readers_give(scene):
    import subprocess
    import sys

    from evsort.datasets import demo

    res = subprocess.run([sys.executable, "-c", _PLAIN_PROBE.format(path=str(demo.path(scene)))],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    got = json.loads(res.stdout.strip().splitlines()[-1])
    assert got["rc"] == 0 and not got["numba"]
    assert got["plain"] == got["compiled"] and got["plain"]["events"] > 500_000


def _described(**over):
    d = {"path": "rec.aedat4", "format": "aedat4", "width": 346, "height": 260, "events": 1234,
         "t_start_us": 10, "t_end_us": 2010, "duration_us": 2000, "on_fraction": 0.5, "on_events": 617,
         "off_events": 617, "mean_rate_hz": 617_000.0, "peak_rate_hz_by_bin_us": {"1000": 1.2e6},
         "streams": {"events": 1234, "frames": 3}, "declared_streams": ["events", "frames"], "repaired": {},
         "metadata": {"camera": "DAVIS346"}}
    d.update(over)
    return d


def test_the_panel_is_a_closed_box_with_one_line_per_figure():
    from evsort.app.cli.info import render

    text = render(_described())
    lines = text.splitlines()
    assert lines[0].startswith("╭─ rec.aedat4 ─") and lines[0].endswith("╮")
    assert lines[-1].startswith("╰─") and lines[-1].endswith("╯")
    assert len({len(line) for line in lines}) == 1  # every line as wide as the box (all one cell per character)
    assert lines[1].split("│")[1].strip() == "format  aedat4"
    body = dict(line[1:-1].strip().split("  ", 1) for line in lines[1:-1])
    body = {k: v.strip() for k, v in body.items()}
    assert body["sensor"] == "346 × 260" and body["events"] == "1,234" and body["duration"] == "2 ms"
    assert body["other streams"] == "frames 3" and body["camera"] == "DAVIS346"
    assert {line.index(k) + len(k) for line, k in zip(lines[1:-1], body)} == {len("│ other streams")}
    assert "\x1b[" not in text


def test_the_panel_fits_the_terminal_and_colours_only_when_asked():
    from evsort.app.cli.info import render

    long = _described(metadata={"note": "x" * 300, "wide": "漢字" * 40})
    narrow = render(long, columns=60).splitlines()
    assert {len(line) for line in narrow[:-1] if "漢" not in line} == {60}
    assert any(line.rstrip(" │").endswith("…") for line in narrow if "xxx" in line)
    wide_line = next(line for line in narrow if "漢" in line)
    cells = sum(2 if "\u4e00" <= c <= "\u9fff" else 1 for c in wide_line)
    assert cells == 60  # wide characters take two cells
    colored = render(_described(), color=True)
    assert "\x1b[1;36m" in colored and colored.count("\x1b[0m") == len(colored.splitlines()) - 1


def test_info_on_the_demo_prints_its_panel_without_rich():
    import subprocess
    import sys

    from evsort.datasets import demo

    probe = ("import contextlib, io, sys\nfrom evsort.app.cli.main import main\n"
             "with contextlib.redirect_stdout(io.StringIO()) as out:\n"
             f"    rc = main(['info', {str(demo.path('freefall'))!r}])\n"
             "print(rc, 'rich' in sys.modules, 'numba' in sys.modules)\nprint(out.getvalue())")
    res = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    first, *panel = res.stdout.splitlines()
    assert first == "0 False False"
    assert "796,135" in "\n".join(panel) and panel[0].startswith("╭─")
