"""Sink stages: a pipeline file names where its decisions go.

Each stage wraps one of the engine's result sinks (:mod:`evsort.inspection.sinks`)
and writes the result row (:func:`~evsort.inspection.results.decision_row`) of
every decision that reaches it — revisions included, as correction records.
Put them after the sorter::

    [[stage]]
    use = "csv_sink"
    [stage.params]
    path = "results.csv"

    [[stage]]
    use = "udp_sink"
    [stage.params]
    port = 9999

A sink that fails (cannot open its file, a write error) prints one line naming
it and stops writing; the pipeline and the other sinks go on with every row.
``evsort classify`` and ``evsort run`` take the enabled sink stages out of the
pipeline and feed them like their own ``--out``/``--db``/``--sink`` targets
(:func:`take_result_sinks`): a batch then writes each recording's rows once it
is committed, and a resumed batch appends to CSV and JSON-lines files.
"""

from __future__ import annotations

import sys
import uuid

from pydantic import Field

from evsort.inspection.objects import Decision
from evsort.inspection.results import decision_row
from evsort.inspection.sinks import CsvSink, JsonlSink, ResultSink, RunInfo, SqliteSink, StdoutSink, UdpSink
from evsort.inspection.stages import SinkStage, StageConfig, StageKind, StreamContext

__all__ = [
    "CsvSinkStage",
    "JsonlSinkStage",
    "ResultSinkStage",
    "SqliteSinkStage",
    "StdoutSinkStage",
    "UdpSinkStage",
    "take_result_sinks",
]


class ResultSinkStage(SinkStage):
    """Base of the sink stages: one :class:`ResultSink`, opened at the stream's start and closed at its end."""

    def open(self, append: bool = False) -> ResultSink:  # pragma: no cover - each sink stage defines it
        raise NotImplementedError

    def setup(self, context: StreamContext) -> None:
        super().setup(context)
        self.error: str | None = None
        self._warned = False
        self._sink: ResultSink | None = None
        self._run = RunInfo(uuid.uuid4().hex[:12], context.source or "")
        try:
            self._sink = self.open()
        except Exception as e:  # noqa: BLE001 - a sink that cannot open must not stop the pipeline
            self._fail(e)

    @property
    def label(self) -> str:
        return self._sink.name if getattr(self, "_sink", None) is not None else self.name

    def _fail(self, e: BaseException) -> None:
        self.error = f"{type(e).__name__}: {e}"
        print(f"evsort: sink {self.label} ({self.name}) failed: {self.error}; it writes nothing more", file=sys.stderr)
        sink, self._sink = self._sink, None
        if sink is not None:
            try:
                sink.close()
            except Exception:  # noqa: BLE001 - already reported
                pass

    def process(self, item) -> None:
        if not isinstance(item, Decision):
            if not self._warned:
                self._warned = True
                print(f"evsort: sink {self.name} sees object samples, not decisions: put it after the classifier "
                      "or the sorter", file=sys.stderr)
            return
        if self._sink is None:
            return
        try:
            self._sink.write(self._run, [decision_row(item, self.context.source if self.context else None)])
        except Exception as e:  # noqa: BLE001 - any failure of one sink must not stop the others
            self._fail(e)

    def finish(self) -> list:
        if getattr(self, "_sink", None) is not None:
            try:
                self._sink.close()
            except Exception as e:  # noqa: BLE001
                self._fail(e)
            self._sink = None
        return []


class PathConfig(StageConfig):
    path: str = Field(..., min_length=1, description="File to write", json_schema_extra={"path": True})
    append: bool = Field(False, description="Append to the file instead of starting it afresh")


class CsvSinkStage(ResultSinkStage):
    """Result rows to a CSV file (header of every column)."""

    name = "csv_sink"
    summary = "Result rows of the decisions to a CSV file"
    Config = PathConfig

    def open(self, append: bool = False) -> ResultSink:
        return CsvSink(self.config.path, append or self.config.append)


class JsonlSinkStage(ResultSinkStage):
    """Result rows as JSON lines."""

    name = "jsonl_sink"
    summary = "Result rows of the decisions as JSON lines"
    Config = PathConfig

    def open(self, append: bool = False) -> ResultSink:
        return JsonlSink(self.config.path, append or self.config.append)


class SqliteConfig(StageConfig):
    path: str = Field(..., min_length=1, description="SQLite database (runs, objects, failed tables)",
                      json_schema_extra={"path": True})


class SqliteSinkStage(ResultSinkStage):
    """Result rows to a SQLite database (``runs``, ``objects``, ``failed`` tables)."""

    name = "sqlite_sink"
    summary = "Result rows of the decisions to a SQLite database (runs, objects, failed)"
    Config = SqliteConfig

    def open(self, append: bool = False) -> ResultSink:
        return SqliteSink(self.config.path)


class UdpConfig(StageConfig):
    host: str = Field("127.0.0.1", min_length=1, description="Receiver's address (a PLC or valve controller)")
    port: int = Field(..., ge=1, le=65535, description="Receiver's UDP port")


class UdpSinkStage(ResultSinkStage):
    """One JSON datagram per result row."""

    name = "udp_sink"
    summary = "Result rows of the decisions as JSON datagrams to HOST:PORT (default 127.0.0.1)"
    Config = UdpConfig

    def open(self, append: bool = False) -> ResultSink:
        return UdpSink(self.config.port, self.config.host)


class StdoutSinkStage(ResultSinkStage):
    """Result rows as JSON lines on standard output."""

    name = "stdout_sink"
    summary = "Result rows of the decisions as JSON lines on standard output"

    def open(self, append: bool = False) -> ResultSink:
        return StdoutSink()


def take_result_sinks(pipeline, append: bool = False, on_error=None) -> list[ResultSink]:
    """Open the pipeline's enabled sink stages as result sinks and take them out of it.

    What ``evsort classify`` and ``evsort run`` do: the command writes the rows
    (for a batch, one recording at a time as it is committed) instead of every
    worker process opening the same files. ``append`` opens CSV and JSON-lines
    files for appending (a resumed batch). A sink that cannot open is reported
    (``on_error(name, message)``, default a line on stderr) and left out; the
    others still get every row.
    """
    report = on_error or (lambda name, msg: print(f"evsort: sink {name} failed: {msg}", file=sys.stderr))
    sinks = []
    for step in list(pipeline.steps):
        if step.enabled and step.kind is StageKind.SINK and isinstance(step.stage, ResultSinkStage):
            try:
                sinks.append(step.stage.open(append))
            except Exception as e:  # noqa: BLE001 - one sink that cannot open must not stop the run
                report(f"{step.id} ({step.use})", f"{type(e).__name__}: {e}")
            pipeline.remove(step.id)
    return sinks
