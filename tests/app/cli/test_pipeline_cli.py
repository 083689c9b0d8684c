"""``evsort filter``, ``evsort plugins list|show`` and ``evsort config list|show``."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

from evsort.app.cli.main import main
from evsort.inspection.events import Events, RecordingChunk, Triggers
from evsort.inspection.io import base as io_base
from evsort.inspection.io import open_recording, open_writer

PIPE = """
[pipeline]
name = "cli-test"
packet_us = 500

[[stage]]
use = "toy_min_x"
[stage.params]
min_x = 4

[[stage]]
use = "toy_pass"

[[stage]]
use = "toy_tracker"
"""


def write_npz(path: Path, ev: Events, triggers=None):
    with open_writer(path, ev.width, ev.height) as w:
        w.write(RecordingChunk(ev, triggers=triggers))
    return path


def read_events(path: Path) -> Events:
    with open_recording(path) as r:
        return r.read_all().events


@pytest.fixture
def recording(tmp_path):
    n = 20_000
    rng = np.random.default_rng(3)
    t = np.sort(rng.integers(0, 100_000, n))
    ev = Events(t, rng.integers(0, 32, n), rng.integers(0, 16, n), rng.choice([-1, 1], n), 32, 16)
    trig = Triggers(np.array([10, 50_000]), np.array([1, 2], np.int8))
    return write_npz(tmp_path / "in.npz", ev, trig), ev


@pytest.fixture
def pipe_file(tmp_path, global_toys):
    p = tmp_path / "pipe.toml"
    p.write_text(PIPE)
    return p


@pytest.fixture(params=[False, True], ids=["writer-in-caller", "writer-thread"])
def writer_thread(request, monkeypatch):
    """Both ways evsort filter writes: in its own thread (a core free) or in the caller's (a busy machine)."""
    from evsort.app.cli import pipeline_cli

    monkeypatch.setattr(pipeline_cli, "_spare_core", lambda: request.param)
    return request.param


def run_cli(capsys, *args):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def test_filter_writes_the_filtered_stream_and_a_summary(recording, pipe_file, tmp_path, capsys, writer_thread):
    src, ev = recording
    dst = tmp_path / "out.npz"
    code, out, err = run_cli(capsys, "filter", src, dst, "--config", pipe_file, "--set", "toy_min_x.min_x=10")
    assert code == 0, err
    got = read_events(dst)
    assert got == ev[ev.x >= 10]
    with open_recording(dst) as r:
        assert r.read_all().triggers.t.tolist() == [10, 50_000]  # side streams travel with their packets
    assert f"{len(ev):,} events in, {len(got):,} written" in out
    assert "toy_min_x" in out and "toy_pass" in out
    assert "not run by evsort filter (not filters): toy_tracker" in out


def test_filter_json_report_and_perf(recording, pipe_file, tmp_path, capsys):
    src, ev = recording
    dst = tmp_path / "out.npz"
    code, out, err = run_cli(capsys, "filter", src, dst, "-c", pipe_file, "--perf", "--json", "--packet-events", "1000")
    assert code == 0, err
    rep = json.loads(out)
    assert rep["events_in"] == len(ev) and rep["events_out"] == int(np.count_nonzero(ev.x >= 4))
    assert rep["packets"] == 20 and rep["skipped_stages"] == ["toy_tracker"]
    stages = {s["id"]: s for s in rep["stages"]}
    assert set(stages) == {"(source)", "toy_min_x", "toy_pass", "(runner)"}
    assert stages["toy_min_x"]["events_in"] == len(ev) and stages["toy_min_x"]["ns"] > 0
    assert stages["toy_pass"]["events_in"] == rep["events_out"]


def test_filter_with_perf_prints_timing_columns(recording, pipe_file, tmp_path, capsys):
    src, _ = recording
    code, out, _ = run_cli(capsys, "filter", src, tmp_path / "o.npz", "-c", pipe_file, "--perf", "--packet-us", "1000")
    assert code == 0
    assert "ns/event" in out and "(source)" in out and "(runner)" in out
    assert "latency per packet: packet span 1000 us + processing" in out


def test_a_failing_stage_stops_with_one_line_and_a_readable_output(
    recording, tmp_path, global_toys, capsys, writer_thread
):
    src, ev = recording
    cfg = tmp_path / "boom.toml"
    cfg.write_text('[[stage]]\nuse = "toy_boom"\n[stage.params]\nat_us = 600000\n')
    dst = tmp_path / "out.npz"
    code, out, err = run_cli(capsys, "filter", src, dst, "-c", cfg, "--set", "toy_boom.at_us=60000")
    assert code == 2
    line = err.strip().splitlines()[-1]
    assert (
        line.startswith("evsort: error: ")
        and "stage 'toy_boom' failed on packet [60000, 60500) us: ValueError: kaboom" in line
    )
    assert "Traceback" not in err
    assert "stopped at an error" in out
    # closed properly, and holding every packet before the failing one
    assert read_events(dst) == ev[ev.t < 60_000]


class _BrokenAfterFirstChunk(io_base.Reader):
    format = "toybroken"
    extensions = (".toybroken",)
    has_magic = False

    def __init__(self, path, *, repair=False):
        super().__init__(path, repair=repair)
        self.info = io_base.StreamInfo(str(path), "toybroken", 8, 8)

    def _chunks(self):
        t = np.arange(0, 5000, 5)
        yield RecordingChunk(Events(t, t % 8, t % 8, np.ones_like(t), 8, 8))
        raise self.error("record is truncated", offset=1234)


def test_an_input_error_midway_closes_the_output(tmp_path, pipe_file, capsys, monkeypatch, writer_thread):
    monkeypatch.setitem(io_base.READERS, "toybroken", _BrokenAfterFirstChunk)
    src = tmp_path / "bad.toybroken"
    src.write_bytes(b"x")
    dst = tmp_path / "out.npz"
    code, out, err = run_cli(capsys, "filter", src, dst, "-c", pipe_file)
    assert code == 2
    assert err.strip().endswith("bad.toybroken: byte 1234: record is truncated")
    # the complete packets before the error, filtered (x >= 4); the packet in progress is lost
    t = np.arange(0, 5000, 5)
    assert len(read_events(dst)) == int(np.count_nonzero((t < 4500) & (t % 8 >= 4)))


@pytest.mark.parametrize(
    "args, message",
    [
        (["--config", "nope"], "unknown preset 'nope'"),
        (
            ["--config", "PIPE", "--set", "toy_min_x.min_x=-3"],
            "toy_min_x.min_x: Input should be greater than or equal to 0, got -3 (allowed: >= 0, <= 4096)",
        ),
        (["--config", "PIPE", "--set", "toy_mn_x.min_x=3"], "did you mean 'toy_min_x'"),
        (["--config", "PIPE", "--packet-us", "10", "--packet-events", "5"], "not both"),
        (["--config", "PIPE", "--packet-us", "0"], "--packet-us must be between 1 and 10,000,000, got 0"),
    ],
)
def test_filter_argument_errors_are_one_line(recording, pipe_file, tmp_path, capsys, args, message):
    src, _ = recording
    args = [str(pipe_file) if a == "PIPE" else a for a in args]
    code, _, err = run_cli(capsys, "filter", src, tmp_path / "o.npz", *args)
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o.npz").exists()


def test_filter_refuses_to_overwrite_its_input(recording, pipe_file, capsys):
    src, _ = recording
    code, _, err = run_cli(capsys, "filter", src, src, "-c", pipe_file)
    assert code == 2 and "is the input file" in err


def test_plugins_list_shows_every_stage_with_its_fields(global_toys, capsys):
    code, out, _ = run_cli(capsys, "plugins", "list", "--json")
    assert code == 0
    rows = {r["name"]: r for r in json.loads(out)}
    typed = rows["toy_typed"]
    assert (
        typed["kind"] == "filter"
        and typed["summary"] == "Every field type."
        and typed["distribution"] == "(registered in-process)"
    )
    f = {x["name"]: x for x in typed["fields"]}
    assert f["count"] == {"name": "count", "type": "int", "default": 3, "required": False, "range": ">= 1, <= 10",
                          "unit": "events", "help": "An integer."}
    assert f["mode"]["type"] == "'fast' | 'exact'" and f["mode"]["range"] == "one of 'fast', 'exact'"
    assert f["path"]["type"] == "path | None" and f["sizes"]["default"] == [1, 2]
    code, out, _ = run_cli(capsys, "plugins", "list")
    assert (
        code == 0 and "toy_typed" in out and "count: int = 3" in out and "[>= 1, <= 10]" in out and "An integer." in out
    )
    code, out, _ = run_cli(capsys, "plugins", "list", "--kind", "tracker", "--json")
    assert code == 0 and {r["kind"] for r in json.loads(out)} == {"tracker"}
    code, _, err = run_cli(capsys, "plugins", "list", "--kind", "filtr")
    assert code == 2 and "did you mean 'filter'" in err


def test_plugins_list_markdown(global_toys, capsys):
    code, out, _ = run_cli(capsys, "plugins", "list", "--markdown")
    assert code == 0 and out.startswith("# Pipeline stages\n")
    assert "### `toy_typed`" in out and "| `count` | int | `3` | >= 1, <= 10 | events | An integer. |" in out
    assert out.index("## Filter stages") < out.index("## Tracker stages") < out.index("## Classifier stages")


def test_plugins_show(global_toys, capsys):
    code, out, _ = run_cli(capsys, "plugins", "show", "toy_min_x")
    assert code == 0 and "toy_min_x" in out and "min_x: int = 0" in out and "Keeps events with x >= min_x." in out
    code, out, _ = run_cli(capsys, "plugins", "show", "toy_min_x", "--json")
    assert json.loads(out)["fields"][0]["unit"] == "px"
    code, _, err = run_cli(capsys, "plugins", "show", "toy_mni_x")
    assert code == 2 and "unknown stage 'toy_mni_x'; did you mean 'toy_min_x'" in err


def test_config_list_and_show(capsys, pipe_file, global_toys):
    code, out, _ = run_cli(capsys, "config", "list", "--json")
    names = {r["name"] for r in json.loads(out)}
    assert code == 0 and {"freefall", "conveyor"} <= names
    code, out, _ = run_cli(capsys, "config", "show", "freefall")
    assert code == 0 and out.startswith("# Free fall")
    spec = tomllib.loads(out)
    assert spec["pipeline"]["packet_us"] == 500
    assert {"use": "stc", "params": {"k": 2, "dt_us": 2000, "radius": 1, "same_polarity": False}} in spec["stage"]
    code, out, _ = run_cli(capsys, "config", "show", pipe_file, "--resolved", "--set", "toy_min_x.min_x=9")
    assert code == 0 and tomllib.loads(out)["stage"][0]["params"] == {"min_x": 9}
    code, _, err = run_cli(capsys, "config", "show", "frefall")
    assert code == 2 and "did you mean 'freefall'" in err


@pytest.mark.real_data
def test_filter_on_a_real_recording_does_not_depend_on_packet_cutting(real, tmp_path, capsys):
    """The freefall preset's filters over a real DAVIS240C file: the same events survive whatever the packets."""
    from evsort.inspection.packets import Packet
    from evsort.inspection.registry import registry

    src = real("aedat2/davis240c_IMU_translBoxes.aedat")
    outs = []
    for cut in (["--packet-us", "500"], ["--packet-events", "777"], ["--packet-us", "20000"]):
        dst = tmp_path / f"out{len(outs)}.npz"
        code, out, err = run_cli(capsys, "filter", src, dst, "--config", "freefall", "--json", *cut)
        assert code == 0, err
        rep = json.loads(out)
        assert rep["skipped_stages"] == ["meanshift"] and rep["events_in"] == 162_771
        outs.append(read_events(dst))
    assert outs[0] == outs[1] == outs[2]
    with open_recording(src) as r:
        ev = r.read_all().events
    stc = registry.create("stc", {"k": 2, "dt_us": 2000})
    whole = stc.process(Packet(ev, int(ev.t[0]), int(ev.t[-1]) + 1)).events
    assert outs[0] == whole  # one packet holding everything gives the same answer
    assert 0.005 < len(whole) / len(ev) < 0.95  # sparse scene: few events have 2 supporters within 2 ms


def test_the_spelled_out_stage_kinds_are_stage_kinds_values():
    from evsort.app.cli.pipeline_cli import STAGE_KINDS
    from evsort.inspection.stages import StageKind

    assert list(STAGE_KINDS) == [k.value for k in StageKind]


def test_plugins_list_names_the_kinds_on_an_unknown_kind(capsys):
    assert main(["plugins", "list", "--kind", "filters"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("evsort: error: --kind 'filters': unknown kind") and "filter, tracker, object" in err


@pytest.mark.parametrize(("cores", "loadavg", "spare"), [
    (2, "1.90 1.50 1.00 1/300 77", True),  # only this process runs: the trailing average does not matter
    (2, "0.10 0.10 0.10 2/300 77", False),  # another thread runs now
    (4, "3.00 3.00 3.00 3/300 77", True),  # two others on four cores leave one free
    (1, "0.00 0.00 0.00 1/300 77", False),  # one core: no second thread
    (2, "0.50 0.40 0.30", True),  # no runnable count: the 1-minute average (0.5 <= 1)
])
def test_the_writer_thread_runs_when_a_core_is_free_now(monkeypatch, tmp_path, cores, loadavg, spare):
    from evsort.app.cli import pipeline_cli

    (tmp_path / "loadavg").write_text(loadavg + "\n")
    monkeypatch.setattr(pipeline_cli, "_LOADAVG", str(tmp_path / "loadavg"))
    monkeypatch.setattr(pipeline_cli.os, "sched_getaffinity", lambda pid: set(range(cores)), raising=False)
    monkeypatch.setattr(pipeline_cli.os, "getloadavg", lambda: tuple(float(v) for v in loadavg.split()[:3]))
    assert pipeline_cli._spare_core() is spare
