"""Sink stages named in a pipeline file: every decision (and revision) as a row; a failing sink loses no other rows."""

import json
import socket
import sqlite3

import pytest

from evsort.inspection.pipeline import Pipeline
from evsort.inspection.runner import Runner
from evsort.inspection.sinks import read_csv_rows
from evsort.plugins.sinks.stages import take_result_sinks

TOML = """
[pipeline]
name = "sinks"
packet_us = 500

[[stage]]
use = "eject"
[stage.params]
line = [[446.0, 0.0], [446.0, 260.0]]
eject_classes = ["bad"]
refine_window_us = 5000

[[stage]]
use = "csv_sink"
id = "broken"
[stage.params]
path = "{missing}"

[[stage]]
use = "csv_sink"
[stage.params]
path = "{csv}"

[[stage]]
use = "jsonl_sink"
[stage.params]
path = "{jsonl}"

[[stage]]
use = "sqlite_sink"
[stage.params]
path = "{db}"

[[stage]]
use = "udp_sink"
[stage.params]
port = {port}
"""


@pytest.fixture
def files(tmp_path):
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    names = {
        "missing": tmp_path / "no_such_dir" / "x.csv",
        "csv": tmp_path / "r.csv",
        "jsonl": tmp_path / "r.jsonl",
        "db": tmp_path / "r.sqlite",
        "port": rx.getsockname()[1],
    }
    (tmp_path / "p.toml").write_text(TOML.format(**names))
    yield tmp_path / "p.toml", names, rx
    rx.close()


def _pipeline(path, toys):
    pipe = Pipeline.load(path)
    pipe.insert(0, toys.ScriptedTracker())
    pipe.insert(1, toys.AllBad())
    pipe.validate()
    return pipe


def test_the_sinks_of_a_pipeline_file_write_every_row_and_a_broken_one_is_named(files, handoff_toys, capsys):
    path, names, rx = files
    pipe = _pipeline(path, handoff_toys)
    decided = []
    for res in Runner(pipe).run([handoff_toys.events()]):
        decided += [*res.decisions, *res.revisions]
    assert len(decided) >= 2  # the first decision and at least one refined firing time
    err = capsys.readouterr().err
    assert "sink csv_sink (csv_sink) failed" in err and "no_such_dir" in err
    rows = read_csv_rows(names["csv"])
    assert [r["revision"] for r in rows] == [d.revision for d in decided]
    assert rows[-1]["eject_t_us"] == decided[-1].actuate_at_us and rows[0]["eject_t0_us"] == decided[0].actuate_at_us
    lines = [json.loads(x) for x in names["jsonl"].read_text().splitlines()]
    assert [x["revision"] for x in lines] == [d.revision for d in decided]
    with sqlite3.connect(names["db"]) as db:
        assert db.execute("SELECT COUNT(*) FROM objects").fetchone()[0] == len(decided)
    grams = [json.loads(rx.recv(65536)) for _ in decided]
    assert [g["revision"] for g in grams] == [d.revision for d in decided]


def test_a_sink_that_fails_while_writing_stops_alone(files, handoff_toys, capsys):
    path, names, _ = files
    pipe = _pipeline(path, handoff_toys)
    jsonl = pipe.step("jsonl_sink").stage
    runner = Runner(pipe)
    decided = 0
    for i, res in enumerate(runner.run([handoff_toys.events()])):
        decided += len(res.decisions) + len(res.revisions)
        if decided and jsonl._sink is not None:
            jsonl._sink._fh.close()  # the next write fails
    assert "sink jsonl:" in capsys.readouterr().err
    assert jsonl.error is not None
    assert len(read_csv_rows(names["csv"])) == decided


def test_classify_and_run_take_the_sink_stages_out_of_the_pipeline(files, handoff_toys, capsys):
    path, names, _ = files
    pipe = _pipeline(path, handoff_toys)
    sinks = take_result_sinks(pipe)
    assert [s.name.split(":")[0] for s in sinks] == ["csv", "jsonl", "sqlite", "udp"]
    assert "broken (csv_sink)" in capsys.readouterr().err
    assert not [s for s in pipe.steps if s.kind.value == "sink"]
    for s in sinks:
        s.close()


def test_sink_parameters_are_checked_like_every_stage(tmp_path):
    from evsort.inspection.errors import ConfigError

    bad = tmp_path / "bad.toml"
    bad.write_text('[[stage]]\nuse = "udp_sink"\n[stage.params]\nport = 70000\n')
    with pytest.raises(ConfigError, match="udp_sink.port"):
        Pipeline.load(bad)
