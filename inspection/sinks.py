"""Where result rows go: CSV, JSON lines, SQLite, UDP datagrams (a PLC or valve controller), stdout.

Every sink takes rows of :mod:`~evsort.inspection.results` through
``write(run, rows)``, where ``run`` describes the recording the rows come from
(a :class:`RunInfo`). Batch jobs call it once per finished recording (SQLite
commits that recording in one transaction); live runs call it as decisions come.
:class:`SinkSet` fans rows out: a sink that fails is reported by its name, put
aside, and the others go on with every row.

Open one from text with :func:`open_sink`: ``results.csv``, ``rows.jsonl``,
``results.sqlite`` (or ``.db``), ``udp://HOST:PORT`` (``udp://:9999`` and
``udp:9999`` mean 127.0.0.1), ``-`` or ``stdout``.
"""

from __future__ import annotations

import csv
import io
import json
import os
import socket
import sqlite3
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path

from .errors import ConfigError
from .results import ALL_COLUMNS, COLUMN_TYPES

__all__ = [
    "DEFAULT_UDP_HOST",
    "CsvSink",
    "JsonlSink",
    "ResultSink",
    "RunInfo",
    "SinkSet",
    "SqliteSink",
    "StdoutSink",
    "UdpSink",
    "open_sink",
    "read_csv_rows",
]

DEFAULT_UDP_HOST = "127.0.0.1"


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("evsort")
    except Exception:  # noqa: BLE001 - a source checkout without metadata still runs
        return "unknown"


@dataclass
class RunInfo:
    """One recording's run: what the SQLite ``runs`` table holds."""

    run_id: str
    recording: str
    config_hash: str = ""
    model: str = ""
    started: float = field(default_factory=time.time)
    ended: float | None = None
    evsort_version: str = field(default_factory=_version)
    job: str = ""


class ResultSink:
    """Base of the sinks: ``write(run, rows)`` then ``close()``."""

    name = "sink"

    def write(self, run: RunInfo, rows: list[dict]) -> None:  # pragma: no cover - each sink defines it
        raise NotImplementedError

    def write_failed(self, run: RunInfo, error: str) -> None:
        """A recording that could not be processed (only the SQLite sink keeps these)."""

    def close(self) -> None:
        pass


def _cell(v):
    return "" if v is None else v


class CsvSink(ResultSink):
    """Rows appended to a CSV file with a header of :data:`ALL_COLUMNS`."""

    def __init__(self, path: str | os.PathLike, append: bool = False):
        self.path = Path(path)
        self.name = f"csv:{self.path}"
        new = not (append and self.path.exists() and self.path.stat().st_size)
        self._fh = open(self.path, "a" if append else "w", newline="", encoding="utf-8")  # noqa: SIM115 - open until close()
        self._w = csv.writer(self._fh)
        if new:
            self._w.writerow(ALL_COLUMNS)

    def write(self, run, rows):
        for r in rows:
            self._w.writerow([_cell(r.get(c)) for c in ALL_COLUMNS])
        self._fh.flush()

    def close(self):
        self._fh.close()


def _convert(col: str, text: str):
    if text == "":
        return None
    kind = COLUMN_TYPES[col]
    if kind == "INTEGER":
        return int(text)
    if kind == "REAL":
        return float(text)
    return text


def read_csv_rows(path: str | os.PathLike) -> list[dict]:
    """Rows of a results CSV with their types back (empty cells → None)."""
    with open(path, newline="", encoding="utf-8") as fh:
        return [{k: _convert(k, v) for k, v in r.items() if k in COLUMN_TYPES} for r in csv.DictReader(fh)]


class JsonlSink(ResultSink):
    """One JSON object per row and line."""

    def __init__(self, path: str | os.PathLike, append: bool = False):
        self.path = Path(path)
        self.name = f"jsonl:{self.path}"
        self._fh = open(self.path, "a" if append else "w", encoding="utf-8")  # noqa: SIM115 - open until close()

    def write(self, run, rows):
        for r in rows:
            self._fh.write(json.dumps(r) + "\n")
        self._fh.flush()

    def close(self):
        self._fh.close()


#: The SQLite sink's tables: column -> SQL type, in the order rows are written.
_SQLITE_TABLES = {
    "runs": {
        "run_id": "TEXT PRIMARY KEY", "job": "TEXT", "recording": "TEXT", "config_hash": "TEXT", "model": "TEXT",
        "started": "REAL", "ended": "REAL", "evsort_version": "TEXT",
    },
    "objects": {"run_id": "TEXT", **{c: COLUMN_TYPES[c] for c in ALL_COLUMNS}},
    "failed": {"run_id": "TEXT PRIMARY KEY", "recording": "TEXT", "error": "TEXT"},
}


class SqliteSink(ResultSink):
    """A ``runs`` table (one row per recording run) and an ``objects`` table (one row per object).

    ``runs``: run_id, job, recording, config_hash, model, started, ended (Unix
    seconds), evsort_version. ``objects``: run_id then the result columns.
    ``failed``: run_id, recording, error. Each :meth:`write` is one transaction;
    writing the same run again replaces its rows (a resumed batch never
    duplicates them). A file from an older evsort gains the columns added since
    (``ALTER TABLE ... ADD COLUMN``), so a ``--resume`` into it keeps its rows.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.name = f"sqlite:{self.path}"
        self._db = sqlite3.connect(self.path)
        with self._db:
            for table, columns in _SQLITE_TABLES.items():
                spec = ", ".join(f'"{c}" {t}' for c, t in columns.items())
                self._db.execute(f"CREATE TABLE IF NOT EXISTS {table} ({spec})")
                self._add_missing_columns(table, columns)
            self._db.execute("CREATE INDEX IF NOT EXISTS objects_run ON objects (run_id)")
        self._seen: set[str] = set()

    def _add_missing_columns(self, table: str, columns: dict[str, str]) -> None:
        """Bring a file written by an older evsort up to today's columns (rows it holds get NULL there).

        Rows are inserted by column name, so the appended columns' position does not matter.
        """
        present = {row[1] for row in self._db.execute(f"PRAGMA table_info({table})")}
        for name, sql_type in columns.items():
            if name not in present:
                self._db.execute(f'ALTER TABLE {table} ADD COLUMN "{name}" {sql_type}')

    def _insert(self, table: str, verb: str = "INSERT") -> str:
        names = ", ".join(f'"{c}"' for c in _SQLITE_TABLES[table])
        return f"{verb} INTO {table} ({names}) VALUES ({', '.join('?' * len(_SQLITE_TABLES[table]))})"

    def _run_row(self, run):
        d = asdict(run)
        return tuple(d[c] for c in _SQLITE_TABLES["runs"])

    def write(self, run, rows):
        with self._db:  # one transaction: the recording's rows land together or not at all
            if run.run_id not in self._seen:
                self._db.execute("DELETE FROM objects WHERE run_id = ?", (run.run_id,))
                self._db.execute("DELETE FROM failed WHERE run_id = ?", (run.run_id,))
                self._seen.add(run.run_id)
            self._db.execute(self._insert("runs", "INSERT OR REPLACE"), self._run_row(run))
            self._db.executemany(
                self._insert("objects"), [(run.run_id, *(r.get(c) for c in ALL_COLUMNS)) for r in rows]
            )

    def write_failed(self, run, error):
        with self._db:
            self._db.execute("DELETE FROM objects WHERE run_id = ?", (run.run_id,))
            self._db.execute(self._insert("runs", "INSERT OR REPLACE"), self._run_row(run))
            self._db.execute(self._insert("failed", "INSERT OR REPLACE"), (run.run_id, run.recording, error))

    def close(self):
        self._db.close()


class UdpSink(ResultSink):
    """One JSON datagram per row to ``host:port`` (a PLC or valve controller listening there)."""

    def __init__(self, port: int, host: str = DEFAULT_UDP_HOST):
        self.host, self.port = host or DEFAULT_UDP_HOST, int(port)
        self.name = f"udp://{self.host}:{self.port}"
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def write(self, run, rows):
        for r in rows:
            self._sock.sendto(json.dumps(r).encode(), (self.host, self.port))

    def close(self):
        self._sock.close()


class StdoutSink(ResultSink):
    """Rows as JSON lines on standard output (or another text stream)."""

    name = "stdout"

    def __init__(self, stream: io.TextIOBase | None = None):
        self._out = stream

    def write(self, run, rows):
        out = self._out or sys.stdout
        for r in rows:
            out.write(json.dumps(r) + "\n")
        out.flush()


def open_sink(text: str, append: bool = False) -> ResultSink:
    """A sink from its text form (see the module's help)."""
    t = text.strip()
    if t in ("-", "stdout"):
        return StdoutSink()
    if t.startswith("udp:"):
        rest = t[6:] if t.startswith("udp://") else t[4:]
        host, sep, port = rest.rpartition(":")
        if not sep:
            host, port = "", rest
        try:
            return UdpSink(int(port), host or DEFAULT_UDP_HOST)
        except ValueError:
            raise ConfigError(f"sink {text!r}: expected udp://HOST:PORT with a numeric port") from None
    suffix = Path(t).suffix.lower()
    try:
        if suffix == ".csv":
            return CsvSink(t, append)
        if suffix in (".jsonl", ".ndjson", ".json"):
            return JsonlSink(t, append)
        if suffix in (".sqlite", ".sqlite3", ".db"):
            return SqliteSink(t)
    except (OSError, sqlite3.Error) as e:
        raise ConfigError(f"sink {text!r}: cannot open: {e}") from None
    raise ConfigError(f"sink {text!r}: unknown kind; use a .csv, .jsonl or .sqlite path, udp://HOST:PORT or stdout")


class SinkSet:
    """Several sinks fed the same rows; one that fails is reported by name and the others carry on.

    Parameters
    ----------
    sinks : iterable of ResultSink
    on_error : callable(name, message), optional
        Told once per failing sink (default: a line on stderr).
    """

    def __init__(self, sinks: Iterable[ResultSink] = (), on_error: Callable[[str, str], None] | None = None):
        self.sinks = list(sinks)
        self.errors: dict[str, str] = {}
        self._on_error = on_error or (lambda name, msg: print(f"evsort: sink {name} failed: {msg}", file=sys.stderr))

    def _fail(self, sink: ResultSink, e: BaseException) -> None:
        msg = f"{type(e).__name__}: {e}"
        self.errors[sink.name] = msg
        self._on_error(sink.name, msg)

    def _each(self, call) -> None:
        for s in self.sinks:
            if s.name in self.errors:
                continue
            try:
                call(s)
            except Exception as e:  # noqa: BLE001 - any failure of one sink must not stop the others
                self._fail(s, e)

    def write(self, run: RunInfo, rows: list[dict]) -> None:
        self._each(lambda s: s.write(run, rows))

    def write_failed(self, run: RunInfo, error: str) -> None:
        self._each(lambda s: s.write_failed(run, error))

    def close(self) -> None:
        for s in self.sinks:
            try:
                s.close()
            except Exception as e:  # noqa: BLE001
                if s.name not in self.errors:
                    self._fail(s, e)
