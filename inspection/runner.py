"""Running a pipeline over a stream: packets through filters, tracker, object stages, classifier, sorters.

:class:`Runner` cuts a source (a :class:`~evsort.inspection.io.base.Reader`, an
iterable of :class:`~evsort.inspection.events.RecordingChunk`, :class:`Events` or
ready :class:`~evsort.inspection.packets.Packet`\\ s) into packets and pushes each
through the enabled stages by kind:

* filters chain packets (``Packet → Packet``);
* the tracker turns each packet into the object samples it finished;
* object stages map samples (``None`` drops one);
* the classifier turns a sample into a :class:`~evsort.inspection.objects.Decision`;
* sorters map decisions;
* sinks observe whatever flows at their place and pass it on unchanged.

:meth:`Runner.run` is a generator yielding one :class:`PacketResult` per packet as
soon as it is done, so a GUI shows results while the stream runs. At the end of
the stream every stage's ``finish()`` leftovers flow through the stages after it.
Parameters may change while a run goes on, and so may the structure (stages
switched on or off, added, removed, moved through the :class:`Pipeline` methods):
the runner follows at the next packet, setting up stages that join.

A stage that raises stops the run with a :class:`PluginError` naming the stage,
the packet's span ``[t_start, t_end)`` µs and the original message (the original
exception is its ``__cause__``). Sinks get ``finish()`` even then, so the files
they write are closed.

Metering (``counts=True`` or ``perf=True``) adds, per stage, the calls, items and
events in and out and — with ``perf`` — the time spent, like jAER's performance
meter; the extra rows ``(source)`` (reading and packet cutting) and ``(runner)``
(the runner's own overhead) account for the rest of the wall time. Without
metering the per-packet path is one call per stage and one result object.
"""

from __future__ import annotations

import gc
import time
from dataclasses import dataclass, field
from typing import Iterator

from .clock import StreamClock
from .errors import ConfigError, EvsortError, PluginError
from .events import Events, RecordingChunk
from .numba_preload import preload_kernels
from .objects import ObjectSummary
from .packets import Packet, packetize
from .pipeline import Pipeline, PipelineSettings, Step
from .stages import StageKind, StreamContext, validated
from .warm_up import DEFAULT_ROI, synthetic_sample, warm_up_object_stages

__all__ = ["StageMeter", "RunStats", "PacketResult", "StageError", "Runner", "run_pipeline", "open_source"]

_NONE: tuple = ()


class StageMeter:
    """Counters of one stage (or of the ``(source)``/``(runner)`` rows).

    ``items`` are packets for filters and trackers' input, object samples for
    object stages and classifiers' input, decisions after that. ``ns`` is only
    filled with ``perf=True``.
    """

    __slots__ = ("id", "use", "kind", "calls", "items_in", "items_out", "events_in", "events_out", "ns")

    def __init__(self, id: str, use: str, kind: str):
        self.id, self.use, self.kind = id, use, kind
        self.calls = self.items_in = self.items_out = self.events_in = self.events_out = self.ns = 0

    @property
    def ns_per_event(self) -> float:
        return self.ns / self.events_in if self.events_in else float("nan")

    @property
    def mev_per_s(self) -> float:
        return self.events_in / self.ns * 1e3 if self.ns else float("nan")

    @property
    def kept(self) -> float:
        """Fraction of input events passed on (filters)."""
        return self.events_out / self.events_in if self.events_in else float("nan")

    def as_dict(self) -> dict:
        d = {k: getattr(self, k) for k in self.__slots__}
        d["ns_per_event"] = self.ns_per_event
        return d

    def __repr__(self) -> str:
        return (
            f"StageMeter({self.id}: calls={self.calls}, events {self.events_in}->{self.events_out}, "
            f"items {self.items_in}->{self.items_out}, {self.ns / 1e6:.3f} ms)"
        )


@dataclass
class RunStats:
    """What a run did; updated while it runs, complete once the generator is exhausted."""

    source: str | None = None
    width: int = 0
    height: int = 0
    packets: int = 0
    samples: int = 0
    decisions: int = 0
    t_first_us: int | None = None
    t_end_us: int | None = None
    wall_s: float = 0.0
    meters: list[StageMeter] = field(default_factory=list)
    #: Packet span the stream was cut with (None: packets by count).
    packet_span_us: int | None = None
    #: With ``perf``: total and largest time from a packet's arrival to its result (all stages).
    processing_ns: int = 0
    processing_ns_max: int = 0
    #: With ``perf``: time the consumer of :meth:`Runner.run` spent between results (writing, drawing).
    consumer_ns: int = 0
    #: Seconds spent loading the stages' cached kernels before the first packet (:mod:`.numba_preload`).
    preload_s: float = 0.0
    #: With ``perf``: one dict per decision saying where its processing latency (the wall time from the arrival of
    #: its hand-off packet to the decision) went, in ns — ``filters`` (this packet's filters), ``tracker`` (the
    #: tracker's call on this packet: its tracking and the building of every sample it handed on), ``earlier``
    #: (the stages' work on the objects handed on before this one in the same packet), one entry per stage after
    #: the tracker by id (``stage:<id>``), ``summary`` (the runner's :class:`ObjectSummary` of the sample), ``gc``
    #: (Python's garbage collector during the packet, already inside the others) — besides ``object_id`` and
    #: ``processing_latency_us`` (as the sorter stated it; None without a sorter).
    latency_parts: list[dict] = field(default_factory=list)

    @property
    def mean_processing_us(self) -> float:
        """Mean processing time per packet (``perf`` only): latency = packet span + this."""
        return self.processing_ns / self.packets / 1e3 if self.packets and self.processing_ns else float("nan")

    @property
    def events_in(self) -> int | None:
        """Events the source delivered (needs metering)."""
        src = self.meter("(source)")
        return src.events_out if src is not None else None

    def meter(self, id: str) -> StageMeter | None:
        for m in self.meters:
            if m.id == id:
                return m
        return None

    def as_dict(self) -> dict:
        d = {
            k: getattr(self, k)
            for k in (
                "source",
                "width",
                "height",
                "packets",
                "samples",
                "decisions",
                "t_first_us",
                "t_end_us",
                "wall_s",
                "packet_span_us",
                "processing_ns",
                "processing_ns_max",
                "consumer_ns",
            )
        }
        d["meters"] = [m.as_dict() for m in self.meters]
        return d


class PacketResult:
    """What one packet produced.

    Attributes
    ----------
    raw : Packet or None
        The packet as cut from the source (None for end-of-stream leftovers).
    packet : Packet or None
        The packet after the filters (None when a tracker consumed it as a leftover only).
    samples : sequence of ObjectSample
        Samples that passed the object stages during this packet.
    decisions : sequence of Decision
        Decisions (after the sorters) made during this packet.
    revisions : sequence of Decision
        Earlier decisions revised during this packet (``revision`` > 0; a sorter's
        refined firing time), after the stages that follow their sorter.
    final : bool
        True for results of the stages' ``finish()`` at the end of the stream.
    """

    __slots__ = ("raw", "packet", "samples", "decisions", "final", "revisions")

    def __init__(self, raw, packet, samples=_NONE, decisions=_NONE, final=False, revisions=_NONE):
        self.raw = raw
        self.packet = packet
        self.samples = samples
        self.decisions = decisions
        self.revisions = revisions
        self.final = final

    def __repr__(self) -> str:
        span = f"[{self.packet.t_start}, {self.packet.t_end})" if self.packet is not None else "(end)"
        events = len(self.packet) if self.packet is not None else 0
        return f"PacketResult({span}, events={events}, samples={len(self.samples)}, decisions={len(self.decisions)})"


def open_source(source) -> tuple[Iterator, int, int, str | None, dict, bool]:
    """``(items, width, height, label, metadata, are_packets)`` for any supported source."""
    if hasattr(source, "chunks") and hasattr(source, "info"):
        info = source.info
        meta = dict(getattr(info, "metadata", {}) or {})
        return iter(source.chunks()), int(info.width), int(info.height), str(info.path), meta, False
    if isinstance(source, Events):
        return iter([RecordingChunk(source)]), source.width, source.height, None, {}, False
    if isinstance(source, (RecordingChunk, Packet)):
        source = [source]
    it = iter(source)
    first = next(it, None)
    if first is None:
        return iter(()), 0, 0, None, {}, False
    if isinstance(first, Events):
        ev = first

        def wrap(first=first, it=it):
            yield RecordingChunk(first)
            for e in it:
                yield RecordingChunk(e)

        items = wrap()
    elif isinstance(first, (RecordingChunk, Packet)):
        ev = first.events

        def chain(first=first, it=it):
            yield first
            yield from it

        items = chain()
    else:
        raise TypeError(
            f"cannot run a pipeline over {type(first).__name__}; give a Reader, RecordingChunks, Events or Packets"
        )
    return items, ev.width, ev.height, None, {}, isinstance(first, Packet)


class StageError(PluginError):
    """A stage raised (or returned the wrong type) while the pipeline ran.

    Attributes
    ----------
    stage : str
        The stage's id in the pipeline.
    index : int
        Its position among the enabled stages (0-based).
    span_us : (int, int) or None
        The packet's span ``[t_start, t_end)`` in µs; None in setup and at the end of the stream.
    object_id : int or None
        The object being processed, for per-object stages.
    """

    def __init__(self, message: str, stage: str, index: int, span_us=None, object_id=None):
        super().__init__(message)
        self.stage = stage
        self.index = index
        self.span_us = span_us
        self.object_id = object_id


def _pass_through():
    """A fresh identity call (each has its own id: the runner maps calls back to stages by id)."""

    def passed(item):
        return item

    return passed


class Runner:
    """Runs a :class:`Pipeline` over sources.

    Parameters
    ----------
    pipeline : Pipeline
        The stages; only enabled ones run. Parameters may change while running.
    counts : bool
        Count calls, items and events per stage.
    perf : bool
        Also time every stage call (implies ``counts``), and record where each decision's latency went
        (:attr:`RunStats.latency_parts`).
    perf_clock : callable
        The clock of those times (ns): wall time by default; ``time.thread_time_ns`` gives the CPU time of
        the runner's thread, which a loaded machine does not inflate (the latencies stay wall time).
    packet_us, packet_events : int, optional
        Override the pipeline's packet cutting.
    emit_empty : bool, optional
        Yield packets of empty time spans too; default true unless all enabled stages are filters.
    warm_up : bool
        Before the first packet of a pipeline with a tracker, pass one synthetic sample through the
        object and classifier stages that opt in (``warm_up_sample``, :mod:`.warm_up`) and load the
        other stages' cached kernels (:mod:`.numba_preload`), so that the first objects' decisions do
        not pay their start.
    """

    def __init__(
        self,
        pipeline: Pipeline,
        *,
        counts: bool = False,
        perf: bool = False,
        packet_us: int | None = None,
        packet_events: int | None = None,
        emit_empty: bool | None = None,
        warm_up: bool = True,
        perf_clock=time.perf_counter_ns,
    ):
        if packet_us is not None and packet_events is not None:
            raise ConfigError("give packet_us or packet_events, not both")
        if packet_us is not None or packet_events is not None:
            # the same bounds as in a pipeline file
            validated(PipelineSettings, "packet", {"packet_us": packet_us, "packet_events": packet_events})
        self.pipeline = pipeline
        self.perf = perf
        self.perf_clock = perf_clock
        self.counts = counts or perf
        self.packet_us = packet_us
        self.packet_events = packet_events
        self.emit_empty = emit_empty
        self.warm_up = warm_up
        self.stats = RunStats()
        self.context: StreamContext | None = None
        self.clock: StreamClock | None = None
        #: Why the last change of the pipeline's structure made while running was not applied (None: it was).
        self.structure_error: str | None = None
        self._meters: dict[int, StageMeter] = {}
        self._set_up: dict[int, Step] = {}
        self._edge_meters: list[StageMeter] = []
        #: Summaries built this packet whose half length is measured once its decisions are made.
        self._extent_of: list = []

    # setting up ---------------------------------------------------------------------
    def _cut(self) -> dict:
        if self.packet_events is not None:
            return {"span_us": None, "count": self.packet_events}
        if self.packet_us is not None:
            return {"span_us": self.packet_us, "count": None}
        return self.pipeline.packetization

    def _packets(self, items, are_packets: bool) -> Iterator[Packet]:
        if are_packets:
            return items
        emit = self.emit_empty
        if emit is None:
            emit = any(s.kind is not StageKind.FILTER for s in self._steps)
        return packetize(items, **self._cut(), emit_empty=emit)

    def _wrap(self, step: Step, meter: StageMeter):
        """The callable the loops call for ``step``: the bare bound method, or a metering wrapper."""
        proc = step.stage.process
        kind = step.kind
        if kind is StageKind.SINK:
            sink = proc

            def proc(item, _sink=sink):  # a sink is a tap: it observes and passes the item on
                _sink(item)
                return item

        if not self.counts:
            return proc
        ns = self.perf_clock if self.perf else _zero
        m = meter
        if kind is StageKind.FILTER:

            def metered(pkt, _p=proc, _m=m, _ns=ns):
                n = pkt.events.t.shape[0]
                t0 = _ns()
                out = _p(pkt)
                _m.ns += _ns() - t0
                _m.calls += 1
                _m.items_in += 1
                _m.events_in += n
                if out is not None:
                    _m.items_out += 1
                    _m.events_out += _n_events(out)
                return out
        elif kind is StageKind.TRACKER:

            def metered(pkt, _p=proc, _m=m, _ns=ns):
                n = pkt.events.t.shape[0]
                t0 = _ns()
                out = _p(pkt)
                _m.ns += _ns() - t0
                _m.calls += 1
                _m.items_in += 1
                _m.events_in += n
                if out:
                    _m.items_out += len(out)
                    _m.events_out += sum(_n_events(s) for s in out)
                return out
        else:

            def metered(item, _p=proc, _m=m, _ns=ns):
                n = _n_events(item)
                t0 = _ns()
                out = _p(item)
                _m.ns += _ns() - t0
                _m.calls += 1
                _m.items_in += 1
                _m.events_in += n
                if out is not None:
                    _m.items_out += 1
                    _m.events_out += _n_events(out)
                return out

        return metered

    def _compile(self) -> None:
        """The enabled steps as callables: the packet phase (filters, taps) up to the tracker, then the rest."""
        steps = self.pipeline.enabled_steps()
        self._steps = steps
        self._revision = self.pipeline.revision
        for s in steps:
            if id(s) not in self._meters:
                self._meters[id(s)] = StageMeter(s.id, s.use, s.kind.value)
        self._calls = [self._wrap(s, self._meters[id(s)]) for s in steps]
        self._fuse(steps)
        self._index_of = {id(c): i for i, c in enumerate(self._calls)}
        t_idx = next((i for i, s in enumerate(steps) if s.kind is StageKind.TRACKER), len(steps))
        self._packet_calls = self._calls[:t_idx]
        self._tracker = self._calls[t_idx] if t_idx < len(steps) else None
        self._tracker_index = t_idx
        self._sorters = [(i, s.stage) for i, s in enumerate(steps) if s.kind is StageKind.SORTER]
        inner = [self._meters[id(s)] for s in self.pipeline.steps if id(s) in self._meters]
        extra = [m for k, m in self._meters.items() if m not in inner]  # stages removed while running
        self.stats.meters = [*self._edge_meters[:1], *inner, *extra, *self._edge_meters[1:]]

    def _fuse(self, steps: list[Step]) -> None:
        """Let filters take over the filter right in front (:meth:`FilterStage.absorb_previous`).

        A taken-over filter's call becomes a pass-through. Not while counting or
        timing: then every stage runs on its own, so that its figures are its own.
        A filter that took over its neighbour is not itself offered to the next one.
        """
        took = False
        for i, s in enumerate(steps):
            if s.kind is not StageKind.FILTER:
                took = False
                continue
            prev = steps[i - 1] if i else None
            offer = (
                prev.stage
                if (prev is not None and prev.kind is StageKind.FILTER and not took and not self.counts)
                else None
            )
            try:
                took = bool(s.stage.absorb_previous(offer))
            except Exception as e:
                raise self._error(i, e, "in setup (taking over the stage in front)") from e
            if took:
                self._calls[i - 1] = _pass_through()

    def _setup_new(self, where: str = "in setup") -> None:
        """``setup()`` every enabled stage not yet set up in this run."""
        for i, s in enumerate(self._steps):
            if id(s) in self._set_up:
                continue
            try:
                s.stage.setup(self.context)
            except Exception as e:
                self._close_sinks()
                raise self._error(i, e, where) from e
            self._set_up[id(s)] = s

    def _preload(self) -> float:
        """Warm the per-object stages and load the cached kernels of the stages' packages (seconds spent).

        One synthetic sample through the window, representation and classifier stages
        that opt in (:attr:`~evsort.inspection.stages.Stage.warm_up_sample`, :mod:`.warm_up`)
        makes their lazy imports and kernel loads happen now; the tracker's, the
        sorters' and the opted-out object stages' kernels load from the cache
        (:mod:`.numba_preload`). That cost then lies before the first packet instead
        of in the first objects' latency.
        """
        if not self.warm_up or not any(s.kind is StageKind.TRACKER for s in self._steps):
            return 0.0  # no objects, no decisions, no latency: the kernels load at their first calls as before
        t0 = time.perf_counter()
        sensor = (self.context.width, self.context.height)
        done = warm_up_object_stages(self._steps, sensor)
        # the runner's own per-decision work: the summary's track-fit kernel loads (or compiles once) now
        ObjectSummary.from_sample(synthetic_sample(DEFAULT_ROI, sensor))
        # the tracker's and the sorters' packages: their kernels that run only once an object is handed on (sample
        # building, the sorter's prediction) would otherwise load at the first decision; so would those of an object
        # stage that keeps state and so takes no synthetic sample. The filters' run from the first packet (no
        # decision waits on them)
        skipped = set(done.not_opted_in)
        packages = {type(s.stage).__module__.rsplit(".", 1)[0] + "." for s in self._steps
                    if s.kind in (StageKind.TRACKER, StageKind.SORTER) or s.id in skipped}
        preload_kernels(tuple(sorted(packages)))
        return time.perf_counter() - t0

    def _restructure(self) -> None:
        """Follow a change of the pipeline's structure made while running (the GUI's switches).

        Newly enabled stages are set up and join at this packet. A change that
        leaves no runnable chain is not applied: the previous chain keeps running
        and :attr:`structure_error` says why.
        """
        try:
            self.pipeline.validate()
        except ConfigError as e:
            self.structure_error = str(e)
            self._revision = self.pipeline.revision
            return
        self.structure_error = None
        self._compile()
        self._setup_new("in setup (enabled while running)")
        self.stats.preload_s += self._preload()

    # errors -------------------------------------------------------------------------
    def _error(self, index: int, exc: BaseException, where: str, span=None, object_id=None) -> StageError:
        step = self._steps[index]
        msg = str(exc) if isinstance(exc, EvsortError) else f"{type(exc).__name__}: {exc}"
        label = f"stage {step.id!r}" + (f" ({step.use})" if step.id != step.use else "")
        return StageError(f"{label} failed {where}: {msg}", step.id, index, span, object_id)

    def _packet_error(self, index: int, exc, pkt) -> StageError:
        span = (pkt.t_start, pkt.t_end)
        return self._error(index, exc, f"on packet [{span[0]}, {span[1]}) us", span)

    def _check_packet(self, out, index: int, pkt):
        if isinstance(out, Packet):
            return out
        what = "None" if out is None else type(out).__name__
        raise self._packet_error(
            index, TypeError(f"returned {what} instead of a Packet (return packet.with_events(...))"), pkt
        )

    # per-item paths -------------------------------------------------------------------
    def _downstream(self, item, start: int, pkt, is_decision: bool):
        """Push one sample or decision through steps ``start...``: (sample that reached the classifier or the end,
        decision)."""
        sample = None
        calls, steps = self._calls, self._steps
        for j in range(start, len(calls)):
            kind = steps[j].kind
            if kind is StageKind.CLASSIFIER:
                sample = item
            try:
                out = calls[j](item)
            except Exception as e:
                oid = getattr(item, "object_id", None)
                if pkt is not None:
                    span = (pkt.t_start, pkt.t_end)
                    where = f"on object {oid} from packet [{span[0]}, {span[1]}) us"
                else:
                    span, where = None, f"on object {oid} at the end of the stream"
                raise self._error(j, e, where, span, oid) from e
            if out is None:
                return sample, None
            if kind is StageKind.CLASSIFIER:
                is_decision = True
                if getattr(out, "object", False) is None:  # sorters and sinks read the track state from here
                    # the object's half length (only the sorter's refinement reads it, from the next packet on) is
                    # measured after the decision (_measure_extent): off the processing latency
                    if self.perf:
                        t0 = self.perf_clock()
                        out.object = ObjectSummary.from_sample(item, extent=False)
                        self._summary_ns = self.perf_clock() - t0
                    else:
                        out.object = ObjectSummary.from_sample(item, extent=False)
                    self._extent_of.append((out.object, item))
                    if out.source is None:
                        out.source = item.source
            item = out
        if is_decision:
            return sample, item
        return item, None

    def _from_tracker(self, found, pkt, start: int | None = None, is_decision: bool = False):
        samples, decisions = [], []
        start = self._tracker_index + 1 if start is None else start
        for item in found:
            s, d = self._downstream(item, start, pkt, is_decision)
            if s is not None:
                samples.append(s)
            if d is not None:
                decisions.append(d)
        self._measure_extent()
        return samples, decisions

    def _measure_extent(self) -> None:
        """The half lengths of the objects decided in this packet, now that every decision of it is made."""
        for summary, sample in self._extent_of:
            summary.measure_extent(sample)
        self._extent_of.clear()

    def _from_tracker_timed(self, found, pkt, arrived_ns: int, tracker_ns: tuple[int, int]):
        """:meth:`_from_tracker` that also records each decision's :attr:`RunStats.latency_parts` (``perf``)."""
        samples, decisions = [], []
        start = self._tracker_index + 1
        steps = self._steps[start:]
        meters = [self._meters[id(st)] for st in steps]
        t_tracker0, t_tracker1 = tracker_ns
        for item in found:
            t0 = self.perf_clock()
            before = [m.ns for m in meters]
            self._summary_ns = 0
            s, d = self._downstream(item, start, pkt, False)
            if s is not None:
                samples.append(s)
            if d is None:
                continue
            decisions.append(d)
            parts = {
                "object_id": int(d.object_id),
                "processing_latency_us": getattr(d, "processing_latency_us", None),
                "filters": t_tracker0 - arrived_ns,
                "tracker": t_tracker1 - t_tracker0,
                "earlier": t0 - t_tracker1,
            }
            for st, m, b in zip(steps, meters, before):
                parts["stage:" + st.id] = m.ns - b
            parts["summary"] = self._summary_ns
            parts["gc"] = self._gc_ns - self._gc_at_packet
            self.stats.latency_parts.append(parts)
        self._measure_extent()
        return samples, decisions

    def _on_gc(self, phase: str, info: dict) -> None:
        """``gc.callbacks`` hook while a ``perf`` run goes on: the collector's time."""
        if phase == "start":
            self._gc_t0 = self.perf_clock()
        elif self._gc_t0:
            self._gc_ns += self.perf_clock() - self._gc_t0
            self._gc_t0 = 0

    def _revisions(self, pkt) -> list:
        """Decisions the sorters revised during this packet, through the stages after each sorter."""
        out = []
        for i, stage in self._sorters:
            for d in stage.take_revisions():
                _, rev = self._downstream(d, i + 1, pkt, True)
                if rev is not None:
                    out.append(rev)
        return out

    def _packet_from(self, pkt: Packet, start: int) -> PacketResult:
        """A leftover packet from a filter's ``finish()``, through steps ``start...``."""
        for j in range(start, len(self._packet_calls)):
            try:
                out = self._packet_calls[j](pkt)
            except Exception as e:
                raise self._packet_error(j, e, pkt) from e
            pkt = self._check_packet(out, j, pkt)
        if self._tracker is None:
            return PacketResult(None, pkt, final=True)
        try:
            found = self._tracker(pkt)
        except Exception as e:
            raise self._packet_error(self._tracker_index, e, pkt) from e
        s, d = self._from_tracker(found or (), pkt)
        return PacketResult(None, pkt, s, d, final=True, revisions=self._revisions(pkt) if self._sorters else _NONE)

    # the run ----------------------------------------------------------------------------
    def run(self, source) -> Iterator[PacketResult]:
        """Stream ``source`` through the pipeline, yielding one :class:`PacketResult` per packet.

        Raises
        ------
        ConfigError
            When the enabled stages do not make a runnable chain.
        StageError
            (a :class:`PluginError`) when a stage raises, naming it and the packet's span.
        """
        self.pipeline.validate()
        items, width, height, label, meta, are_packets = open_source(source)
        self.stats = stats = RunStats(source=label, width=width, height=height)
        self.structure_error = None
        self._meters: dict[int, StageMeter] = {}
        self._set_up: dict[int, Step] = {}
        self._edge_meters: list[StageMeter] = []
        self._extent_of = []
        if self.counts:
            self._edge_meters = [
                StageMeter("(source)", "(source)", "source"),
                StageMeter("(runner)", "(runner)", "runner"),
            ]
        self._compile()
        cut = self._cut()
        self.clock = clock = StreamClock()
        self.context = StreamContext(width, height, label, cut["span_us"], meta, clock=clock)
        stats.packet_span_us = cut["span_us"]
        self._setup_new()
        stats.preload_s = self._preload()
        packets = self._packets(items, are_packets)
        runner_meter = None
        if self.counts:
            runner_meter = self._edge_meters[1]
            packets = self._metered_source(packets, self._edge_meters[0])
        pipe = self.pipeline
        rev = self._revision
        calls = self._packet_calls
        tracker = self._tracker
        index_of = self._index_of
        sorters = self._sorters
        perf = self.perf
        consumer_ns = 0
        ok = False
        self._gc_ns = self._gc_at_packet = self._gc_t0 = self._summary_ns = 0
        if perf:
            gc.callbacks.append(self._on_gc)
        t_wall = time.perf_counter()
        try:
            n = 0
            for pkt in packets:
                n += 1
                raw = pkt
                cur = None
                if pipe.revision != rev:
                    self._restructure()
                    calls, tracker, index_of, rev = self._packet_calls, self._tracker, self._index_of, self._revision
                    sorters = self._sorters
                if perf:
                    tp = time.perf_counter_ns()
                    tq = tp if self.perf_clock is time.perf_counter_ns else self.perf_clock()
                if tracker is not None:  # decisions need the stream time and the packet's arrival
                    clock.tick(raw.t_end, tp if perf else time.perf_counter_ns())
                try:
                    for cur in calls:
                        pkt = cur(pkt)
                        if pkt.__class__ is not Packet:
                            pkt = self._check_packet(pkt, index_of[id(cur)], raw)
                    if tracker is None:
                        res = PacketResult(raw, pkt)
                    else:
                        cur = tracker
                        if perf:
                            self._gc_at_packet = self._gc_ns
                            t_tracker0 = self.perf_clock()
                            found = tracker(pkt)
                            t_tracker1 = self.perf_clock()
                        else:
                            found = tracker(pkt)
                        if found:
                            s, d = (
                                self._from_tracker_timed(found, pkt, tq, (t_tracker0, t_tracker1))
                                if perf
                                else self._from_tracker(found, pkt)
                            )
                            stats.samples += len(s)
                            stats.decisions += len(d)
                            res = PacketResult(raw, pkt, s, d)
                        else:
                            res = PacketResult(raw, pkt)
                        if sorters:
                            revs = self._revisions(pkt)
                            if revs:
                                res.revisions = revs
                except StageError:
                    raise
                except Exception as e:
                    raise self._packet_error(index_of[id(cur)], e, raw) from e
                if n == 1:
                    stats.t_first_us = raw.t_start
                stats.t_end_us = raw.t_end
                stats.packets = n
                if perf:
                    t0 = time.perf_counter_ns()
                    dt = t0 - tp
                    stats.processing_ns += dt
                    if dt > stats.processing_ns_max:
                        stats.processing_ns_max = dt
                    yield res
                    consumer_ns += time.perf_counter_ns() - t0
                else:
                    yield res
            for res in self._finish():
                if perf:
                    t0 = time.perf_counter_ns()
                    yield res
                    consumer_ns += time.perf_counter_ns() - t0
                else:
                    yield res
            ok = True
        finally:
            stats.wall_s = time.perf_counter() - t_wall
            if perf and self._on_gc in gc.callbacks:
                gc.callbacks.remove(self._on_gc)
            if not ok:
                self._close_sinks()
            stats.consumer_ns = consumer_ns
            if runner_meter is not None:
                runner_meter.calls = stats.packets
                if perf:
                    busy = sum(m.ns for m in stats.meters if m is not runner_meter)
                    runner_meter.ns = max(0, int(stats.wall_s * 1e9) - busy - consumer_ns)

    def _metered_source(self, packets, m: StageMeter):
        ns = self.perf_clock if self.perf else _zero
        it = iter(packets)
        while True:
            t0 = ns()
            pkt = next(it, None)
            m.ns += ns() - t0
            if pkt is None:
                return
            m.calls += 1
            m.items_out += 1
            m.events_out += pkt.events.t.shape[0]
            yield pkt

    def _finish(self) -> Iterator[PacketResult]:
        """Every stage's ``finish()`` in order; leftovers flow through the stages after it."""
        if self.pipeline.revision != self._revision:
            self._restructure()
        for i, s in enumerate(self._steps):
            try:
                left = s.stage.finish() or ()
            except Exception as e:
                raise self._error(i, e, f"at the end of the stream (after t={self.stats.t_end_us} us)") from e
            if s.kind is StageKind.SINK:
                continue
            for item in left:
                if s.kind is StageKind.FILTER:
                    res = self._packet_from(self._check_packet(item, i, item), i + 1)
                else:
                    is_decision = s.kind in (StageKind.CLASSIFIER, StageKind.SORTER)
                    a, b = self._from_tracker((item,), None, i + 1, is_decision)
                    res = PacketResult(None, None, a, b, final=True)
                self.stats.samples += len(res.samples)
                self.stats.decisions += len(res.decisions)
                yield res
            if s.kind is StageKind.SORTER:  # revised at the end (the tracker's last updates, the sorter's own
                # finish): through the stages after the sorter before they finish
                revs = self._revisions(None)
                if revs:
                    yield PacketResult(None, None, final=True, revisions=revs)
        # sinks switched off while running still close their files
        running = {id(s) for s in self._steps}
        self._close_sinks(skip=running)

    def _close_sinks(self, skip=()) -> None:
        """After a failure or an abandoned run: sinks still get ``finish()`` so their files close."""
        for key, s in self._set_up.items():
            if s.kind is StageKind.SINK and key not in skip:
                try:
                    s.stage.finish()
                except Exception:  # the run's own error is the one to report
                    pass

    def run_all(self, source) -> RunStats:
        """Run to the end, discarding per-packet results; return the stats."""
        for _ in self.run(source):
            pass
        return self.stats


def _zero() -> int:
    return 0


def _n_events(item) -> int:
    ev = getattr(item, "events", None)
    return len(ev) if ev is not None else 0


def run_pipeline(pipeline: Pipeline, source, **kwargs) -> RunStats:
    """Run ``pipeline`` over ``source`` to the end (see :class:`Runner` for the options)."""
    return Runner(pipeline, **kwargs).run_all(source)
