"""Result sinks: CSV, JSON lines, SQLite, UDP on loopback, stdout, and a failing sink among others."""

import io
import json
import socket
import sqlite3

import pytest

from evsort.inspection.errors import ConfigError
from evsort.inspection.results import ALL_COLUMNS, RESULT_COLUMNS, compare_key
from evsort.inspection.sinks import (
    CsvSink,
    JsonlSink,
    ResultSink,
    RunInfo,
    SinkSet,
    SqliteSink,
    StdoutSink,
    UdpSink,
    open_sink,
    read_csv_rows,
)


def _rows(recording="a.aedat4", n=3):
    out = []
    for k in range(n):
        r = dict.fromkeys(ALL_COLUMNS)
        r.update(
            recording=recording,
            object_id=k + 1,
            t_start_us=1000 * k,
            t_end_us=1000 * k + 500,
            x_px=1.5 * k,
            y_px=2.0,
            vx_px_per_ms=4.25,
            vy_px_per_ms=0.0,
            label="white" if k % 2 else "borlotti",
            confidence=0.875,
            decision="eject" if k % 2 == 0 else "pass",
            cross_t_us=9000.5,
            eject_t_us=7000 + k,
            nozzle=3 if k % 2 == 0 else None,
            nozzles="3;4" if k % 2 == 0 else None,
            stream_latency_us=500.0,
            processing_latency_us=12.5,
        )
        out.append(r)
    return out


RUN = RunInfo("run-1", "a.aedat4", config_hash="abc", model="m.safetensors")


def test_csv_header_starts_with_the_fixed_columns_and_reads_back(tmp_path):
    s = CsvSink(tmp_path / "r.csv")
    s.write(RUN, _rows())
    s.close()
    header = (tmp_path / "r.csv").read_text().splitlines()[0].split(",")
    assert tuple(header[: len(RESULT_COLUMNS)]) == RESULT_COLUMNS
    assert [compare_key(r) for r in read_csv_rows(tmp_path / "r.csv")] == [compare_key(r) for r in _rows()]


def test_jsonl_and_stdout_write_one_object_per_row(tmp_path):
    s = JsonlSink(tmp_path / "r.jsonl")
    s.write(RUN, _rows())
    s.close()
    assert [json.loads(line) for line in (tmp_path / "r.jsonl").read_text().splitlines()] == _rows()
    buf = io.StringIO()
    StdoutSink(buf).write(RUN, _rows(n=2))
    assert [json.loads(line)["object_id"] for line in buf.getvalue().splitlines()] == [1, 2]


def test_sqlite_runs_and_objects_tables_and_rewriting_a_run_replaces_it(tmp_path):
    db = tmp_path / "r.sqlite"
    s = SqliteSink(db)
    s.write(RUN, _rows())
    s.close()
    s = SqliteSink(db)  # a resumed job writes the same recording's run again
    s.write(RUN, _rows())
    s.write(RunInfo("run-2", "b.aedat4"), _rows("b.aedat4", 2))
    s.write_failed(RunInfo("run-3", "bad.aedat4"), "FormatError: bad magic")
    s.close()
    con = sqlite3.connect(db)
    runs = con.execute(
        "SELECT run_id, recording, config_hash, model, evsort_version FROM runs ORDER BY run_id"
    ).fetchall()
    assert [r[:4] for r in runs] == [
        ("run-1", "a.aedat4", "abc", "m.safetensors"),
        ("run-2", "b.aedat4", "", ""),
        ("run-3", "bad.aedat4", "", ""),
    ]
    assert runs[0][4]
    assert con.execute("SELECT run_id, count(*) FROM objects GROUP BY run_id ORDER BY run_id").fetchall() == [
        ("run-1", 3),
        ("run-2", 2),
    ]
    cols = [d[1] for d in con.execute("PRAGMA table_info(objects)").fetchall()]
    assert tuple(cols[1 : 1 + len(RESULT_COLUMNS)]) == RESULT_COLUMNS
    assert con.execute("SELECT recording, error FROM failed").fetchall() == [("bad.aedat4", "FormatError: bad magic")]
    assert con.execute(
        "SELECT nozzle, confidence FROM objects WHERE object_id = 1 AND run_id = 'run-1'"
    ).fetchone() == (3, 0.875)


def test_udp_datagrams_reach_a_listener_on_loopback():
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(5)
    port = rx.getsockname()[1]
    sink = open_sink(f"udp://:{port}")
    assert isinstance(sink, UdpSink) and sink.host == "127.0.0.1"
    sink.write(RUN, _rows())
    got = [json.loads(rx.recv(65536)) for _ in range(3)]
    sink.close()
    rx.close()
    assert [g["object_id"] for g in got] == [1, 2, 3] and got[0]["eject_t_us"] == 7000


class Broken(ResultSink):
    name = "broken-plc"

    def write(self, run, rows):
        raise ConnectionError("valve controller went away")


def test_a_failing_sink_is_reported_by_name_and_the_others_keep_every_row(tmp_path):
    told = []
    sinks = SinkSet([Broken(), CsvSink(tmp_path / "r.csv")], on_error=lambda name, msg: told.append((name, msg)))
    sinks.write(RUN, _rows())
    sinks.write(RUN, _rows("b", 2))
    sinks.close()
    assert told == [("broken-plc", "ConnectionError: valve controller went away")]
    assert sinks.errors == {"broken-plc": "ConnectionError: valve controller went away"}
    assert len(read_csv_rows(tmp_path / "r.csv")) == 5


def test_open_sink_by_text(tmp_path):
    assert isinstance(open_sink(str(tmp_path / "x.jsonl")), JsonlSink)
    assert isinstance(open_sink("-"), StdoutSink)
    assert open_sink("udp:9999").port == 9999
    with pytest.raises(ConfigError, match="unknown kind"):
        open_sink(str(tmp_path / "x.txt"))
    with pytest.raises(ConfigError, match="numeric port"):
        open_sink("udp://host:abc")
    with pytest.raises(ConfigError, match="cannot open"):
        open_sink(str(tmp_path / "missing" / "x.csv"))


#: The objects columns of a file written before rows carried revisions (evsort of 2026-12-20, first half).
_OLD_OBJECT_COLUMNS = [c for c in ALL_COLUMNS if c not in ("revision", "cross_t0_us", "eject_t0_us")]


def _old_schema_file(path):
    """A results file as the older SqliteSink wrote it, holding one run of two objects."""
    con = sqlite3.connect(path)
    with con:
        con.execute(
            "CREATE TABLE runs (run_id TEXT PRIMARY KEY, job TEXT, recording TEXT, "
            "config_hash TEXT, model TEXT, started REAL, ended REAL, evsort_version TEXT)"
        )
        con.execute(f"CREATE TABLE objects (run_id TEXT, {', '.join(repr(c) for c in _OLD_OBJECT_COLUMNS)})")
        con.execute("CREATE TABLE failed (run_id TEXT PRIMARY KEY, recording TEXT, error TEXT)")
        con.execute("INSERT INTO runs VALUES ('old-1', '', 'old.aedat4', 'abc', '', 1.0, 2.0, '0.0.9')")
        for r in _rows("old.aedat4", 2):
            con.execute(
                f"INSERT INTO objects VALUES ({', '.join('?' * (len(_OLD_OBJECT_COLUMNS) + 1))})",
                ("old-1", *(r[c] for c in _OLD_OBJECT_COLUMNS)),
            )
    con.close()


def test_sqlite_file_from_an_older_evsort_gains_the_new_columns_and_keeps_its_rows(tmp_path):
    db = tmp_path / "old.sqlite"
    _old_schema_file(db)
    rows = _rows()
    for k, r in enumerate(rows):
        r.update(revision=k, cross_t0_us=9000.0 + k, eject_t0_us=6990 + k)
    s = SqliteSink(db)
    s.write(RUN, rows)
    s.close()
    con = sqlite3.connect(db)
    cols = [d[1] for d in con.execute("PRAGMA table_info(objects)").fetchall()]
    assert set(cols) == {"run_id", *ALL_COLUMNS} and len(cols) == len(ALL_COLUMNS) + 1
    got = con.execute(
        "SELECT run_id, object_id, label, nozzle, revision, cross_t0_us, eject_t0_us FROM objects "
        "ORDER BY run_id, object_id"
    ).fetchall()
    assert got == [
        ("old-1", 1, "borlotti", 3, None, None, None),
        ("old-1", 2, "white", None, None, None, None),
        ("run-1", 1, "borlotti", 3, 0, 9000.0, 6990),
        ("run-1", 2, "white", None, 1, 9001.0, 6991),
        ("run-1", 3, "borlotti", 3, 2, 9002.0, 6992),
    ]
    assert con.execute("SELECT run_id, evsort_version FROM runs WHERE run_id = 'old-1'").fetchone() == (
        "old-1",
        "0.0.9",
    )
