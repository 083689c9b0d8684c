"""The runner: packets through stages by kind, leftovers at the end, errors with the stage and span, meters."""

from __future__ import annotations

from typing import Iterator

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from evsort.inspection.errors import ConfigError, PluginError
from evsort.inspection.events import Events, RecordingChunk
from evsort.inspection.io.base import Reader, StreamInfo
from evsort.inspection.packets import packetize
from evsort.inspection.pipeline import Pipeline
from evsort.inspection.runner import Runner, StageError, run_pipeline


def pipe_of(reg, *stages, **settings):
    """Pipeline from (use, params[, id]) tuples or names."""
    p = Pipeline(registry=reg)
    for s in stages:
        if isinstance(s, str):
            s = (s, {})
        p.append(s[0], s[1], id=s[2] if len(s) > 2 else None)
    for k, v in settings.items():
        setattr(p.settings, k, v)
    return p


class ListReader(Reader):
    """A reader over in-memory chunks (what a file reader looks like to the runner)."""

    format = "toylist"

    def __init__(self, chunks, width, height, serial="cam-7"):
        self._list = list(chunks)
        self.path = "memory://toy"
        self.repair = False
        self.repaired = {}
        self.info = StreamInfo("memory://toy", "toylist", width, height, metadata={"serial": serial})

    def _chunks(self) -> Iterator[RecordingChunk]:
        yield from self._list


def test_filters_chain_and_results_come_per_packet(toy_registry, events):
    ev = events(np.arange(0, 2000, 10), x=np.arange(200) % 16)
    p = pipe_of(toy_registry, ("toy_min_x", {"min_x": 4}), ("toy_min_x", {"min_x": 8}, "stricter"), packet_us=500)
    results = list(Runner(p).run(ev))
    assert [(r.packet.t_start, r.packet.t_end) for r in results] == [(0, 500), (500, 1000), (1000, 1500), (1500, 2000)]
    assert all(r.raw.t_start == r.packet.t_start and not r.samples and not r.decisions for r in results)
    out = np.concatenate([r.packet.events.x for r in results])
    assert out.min() >= 8 and len(out) == int(np.count_nonzero(ev.x >= 8))
    assert sum(len(r.raw) for r in results) == len(ev)


def test_every_kind_in_order_with_leftovers_at_the_end(toy_registry, events):
    # 3 busy packets and one nearly empty one: the tracker emits each packet's object one packet later
    t = np.r_[np.arange(0, 500, 50), np.arange(500, 1000, 100), np.arange(1000, 1500, 25), [1600]]
    p = pipe_of(toy_registry, "toy_tracker", ("toy_drop_small", {"min_events": 6}), "toy_parity", "toy_eject_even",
                "toy_collect", packet_us=500)
    runner = Runner(p)
    results = list(runner.run(events(t)))
    per_packet = [(len(r.samples), len(r.decisions), r.final) for r in results]
    # packet 0 (10 ev) emits nothing; packet 1 emits object 1 (10 ev); packet 2 object 2 (5 ev: dropped);
    # packet 3 object 3 (20 ev); finish() gives object 4 (1 event: dropped)
    assert per_packet == [(0, 0, False), (1, 1, False), (0, 0, False), (1, 1, False), (0, 0, True)]
    decisions = [d for r in results for d in r.decisions]
    assert [(d.object_id, d.label, d.action) for d in decisions] == [(1, "even", "eject"), (3, "even", "eject")]
    sink = p["toy_collect"].stage
    assert sink.items == decisions and sink.finished == 1  # the sink saw every decision, and the end
    assert [s.object_id for r in results for s in r.samples] == [1, 3]
    assert all(s.features["seen"] for r in results for s in r.samples)
    st = runner.stats
    assert (st.packets, st.samples, st.decisions, st.t_first_us, st.t_end_us) == (4, 2, 2, 0, 2000)


def test_a_sink_between_filters_sees_packets(toy_registry, events):
    p = pipe_of(toy_registry, ("toy_min_x", {"min_x": 2}), "toy_collect", ("toy_min_x", {"min_x": 10}, "late"))
    results = list(Runner(p).run(events(np.arange(0, 1000, 10))))
    seen = p["toy_collect"].stage.items
    assert len(seen) == len(results) and all(s.events.x.min() >= 2 for s in seen if len(s))
    assert min(int(r.packet.events.x.min()) for r in results if len(r.packet)) >= 10


def test_filter_leftovers_flow_through_the_rest(toy_registry, events):
    p = pipe_of(toy_registry, "toy_delay", ("toy_min_x", {"min_x": 1}), "toy_collect")
    results = list(Runner(p).run(events(np.arange(0, 1000, 10), x=np.r_[np.zeros(50), np.ones(50)])))
    assert [r.final for r in results] == [False, False, True]
    assert len(results[0].packet) == 0  # the delay holds back the first packet
    assert len(results[-1].packet) == 50 and results[-1].raw is None  # the last comes out of finish()
    assert sum(len(p) for p in p["toy_collect"].stage.items) == 50


def test_disabled_stages_are_skipped(toy_registry, events):
    p = pipe_of(toy_registry, ("toy_min_x", {"min_x": 15}), "toy_collect")
    p.disable("toy_min_x")
    out = [r.packet for r in Runner(p).run(events(np.arange(100)))]
    assert sum(len(x) for x in out) == 100
    assert not p["toy_min_x"].stage.setups  # not even set up


def test_setup_gets_the_stream_facts_and_every_run_starts_fresh(toy_registry, events):
    p = pipe_of(toy_registry, "toy_min_x", "toy_tracker", packet_us=250)
    reader = ListReader([RecordingChunk(events(np.arange(0, 1000, 10), w=40, h=30))], 40, 30)
    r = Runner(p)
    list(r.run(reader))
    ctx = p["toy_min_x"].stage.setups[-1]
    assert (ctx.width, ctx.height, ctx.source, ctx.packet_span_us, ctx.metadata) == (
        40,
        30,
        "memory://toy",
        250,
        {"serial": "cam-7"},
    )
    first = [s.object_id for res in r.run(reader) for s in res.samples]
    again = [s.object_id for res in r.run(reader) for s in res.samples]
    assert first == again == [1, 2, 3, 4]  # ids restart: setup() began a new stream
    assert p["toy_min_x"].stage.finished == 3


def test_packets_by_count_and_overrides(toy_registry, events):
    ev = events(np.arange(0, 1000, 10))
    p = pipe_of(toy_registry, "toy_pass", packet_events=30)
    assert [len(r.packet) for r in Runner(p).run(ev)] == [30, 30, 30, 10]
    assert [len(r.packet) for r in Runner(p, packet_us=400).run(ev)] == [40, 40, 20]
    assert [len(r.packet) for r in Runner(p, packet_events=60).run(ev)] == [60, 40]
    assert Runner(p).run_all(ev).packets == 4
    with pytest.raises(ConfigError, match="not both"):
        Runner(p, packet_us=1, packet_events=1)
    with pytest.raises(ConfigError, match=r"packet.packet_events: .*greater than or equal to 1, got 0"):
        Runner(p, packet_events=0)


def test_sources_of_every_kind(toy_registry, events):
    ev = events(np.arange(0, 1000, 10))
    p = pipe_of(toy_registry, "toy_pass")
    chunks = [RecordingChunk(ev[:37]), RecordingChunk(ev[37:])]
    ready = list(packetize(chunks, span_us=500))
    for source in (ev, chunks, iter(chunks), [ev[:50], ev[50:]], ready, RecordingChunk(ev), ListReader(chunks, 16, 8)):
        got = [r.packet for r in Runner(p).run(source)]
        assert sum(len(x) for x in got) == 100 and len(got) == 2
    assert Runner(p).run_all([]).packets == 0
    with pytest.raises(TypeError, match="cannot run a pipeline over int"):
        list(Runner(p).run([1, 2]))


def test_empty_packets_reach_trackers_but_not_filter_only_pipelines(toy_registry, events):
    ev = events([0, 10, 5000])
    assert len(list(Runner(pipe_of(toy_registry, "toy_pass")).run(ev))) == 2
    with_tracker = list(Runner(pipe_of(toy_registry, "toy_pass", "toy_tracker")).run(ev))
    assert len(with_tracker) == 12 and with_tracker[-1].final  # 11 packets of 500 us, then finish()
    assert len(list(Runner(pipe_of(toy_registry, "toy_pass"), emit_empty=True).run(ev))) == 11


def test_a_failing_filter_is_named_with_the_packet_span(toy_registry, events):
    p = pipe_of(toy_registry, "toy_pass", ("toy_boom", {"at_us": 1200}), "toy_collect", packet_us=500)
    r = Runner(p)
    got = []
    with pytest.raises(
        StageError, match=r"^stage 'toy_boom' failed on packet \[1000, 1500\) us: ValueError: kaboom$"
    ) as ei:
        for res in r.run(events(np.arange(0, 3000, 10))):
            got.append(res)
    err = ei.value
    assert isinstance(err, PluginError) and err.stage == "toy_boom" and err.index == 1 and err.span_us == (1000, 1500)
    assert isinstance(err.__cause__, ValueError)
    assert len(got) == 2  # the packets before the failure were delivered
    assert p["toy_collect"].stage.finished == 1  # the sink was still closed


def test_a_filter_returning_none_is_reported(toy_registry, events):
    p = pipe_of(toy_registry, ("toy_boom", {"at_us": 0, "returns_none": True}, "nothing"))
    with pytest.raises(
        StageError,
        match=(
            r"stage 'nothing' \(toy_boom\) failed on packet \[0, 500\) us: TypeError: returned None instead of a "
            r"Packet"
        ),
    ):
        list(Runner(p).run(events([1, 2])))


def test_failing_object_stage_names_the_object_and_packet(toy_registry, events):
    p = pipe_of(toy_registry, "toy_tracker", ("toy_drop_small", {"fail_on": 2}), packet_us=500)
    with pytest.raises(
        StageError,
        match=r"stage 'toy_drop_small' failed on object 2 from packet \[1000, 1500\) us: RuntimeError: bad object",
    ) as ei:
        list(Runner(p).run(events(np.arange(0, 3000, 100))))
    assert ei.value.object_id == 2 and ei.value.span_us == (1000, 1500)


def test_failures_in_setup_and_finish_are_named(toy_registry, toys, events):
    class BadSetup(toys.PassThrough):
        name = "toy_bad_setup"

        def setup(self, context):
            raise KeyError("width")

    class BadFinish(toys.PassThrough):
        name = "toy_bad_finish"

        def finish(self):
            raise RuntimeError("flush failed")

    toy_registry.register(BadSetup)
    toy_registry.register(BadFinish)
    with pytest.raises(StageError, match=r"stage 'toy_bad_setup' failed in setup: KeyError: 'width'"):
        list(Runner(pipe_of(toy_registry, "toy_bad_setup")).run(events([1])))
    with pytest.raises(
        StageError,
        match=r"stage 'toy_bad_finish' failed at the end of the stream \(after t=500 us\): RuntimeError: flush failed",
    ):
        list(Runner(pipe_of(toy_registry, "toy_bad_finish")).run(events([1])))


def test_an_invalid_chain_does_not_start(toy_registry, events):
    p = pipe_of(toy_registry, "toy_tracker", "toy_parity")
    p.disable("toy_tracker")
    with pytest.raises(ConfigError, match="needs an enabled tracker"):
        list(Runner(p).run(events([1])))


def test_abandoning_a_run_closes_the_sinks(toy_registry, events):
    p = pipe_of(toy_registry, "toy_pass", "toy_collect")
    gen = Runner(p).run(events(np.arange(0, 5000, 10)))
    next(gen)
    gen.close()
    assert p["toy_collect"].stage.finished == 1


def test_parameters_change_while_running(toy_registry, events):
    p = pipe_of(toy_registry, ("toy_min_x", {"min_x": 0}), packet_us=500)
    kept = []
    ev = events(np.arange(0, 2000, 10))
    for res in Runner(p).run(ev):
        kept.append(len(res.packet))
        p.set("toy_min_x", "min_x", 8)  # the GUI moves a slider
    later = [int(np.count_nonzero(ev.x[i : i + 50] >= 8)) for i in (50, 100, 150)]
    assert kept == [50, *later]


def test_meters_count_events_and_time(toy_registry, events):
    ev = events(np.arange(0, 2000, 10), x=np.arange(200) % 16)
    p = pipe_of(toy_registry, ("toy_min_x", {"min_x": 8}), "toy_tracker", "toy_parity", packet_us=500)
    counted = Runner(p, counts=True)
    counted.run_all(ev)
    m = {x.id: x for x in counted.stats.meters}
    assert list(m) == ["(source)", "toy_min_x", "toy_tracker", "toy_parity", "(runner)"]
    assert (m["(source)"].events_out, m["(source)"].items_out) == (200, 4)
    f = m["toy_min_x"]
    right = [int(np.count_nonzero(ev.x[i : i + 50] >= 8)) for i in range(0, 200, 50)]
    assert (f.calls, f.items_in, f.items_out, f.events_in, f.events_out, f.ns) == (4, 4, 4, 200, sum(right), 0)
    assert f.kept == sum(right) / 200
    tr = m["toy_tracker"]
    # the tracker hands each packet's object on one packet later; the 4th comes from finish()
    assert (tr.calls, tr.events_in, tr.items_out, tr.events_out) == (4, sum(right), 3, sum(right[:3]))
    assert (m["toy_parity"].items_in, m["toy_parity"].items_out) == (4, 4)
    assert counted.stats.events_in == 200
    timed = Runner(p, perf=True)
    timed.run_all(ev)
    m = {x.id: x for x in timed.stats.meters}
    assert all(m[k].ns > 0 for k in ("(source)", "toy_min_x", "toy_tracker", "toy_parity"))
    assert m["toy_min_x"].ns_per_event == m["toy_min_x"].ns / 200
    busy = sum(x.ns for x in timed.stats.meters)
    assert busy <= timed.stats.wall_s * 1e9 * 1.01
    st = timed.stats
    assert st.packet_span_us == 500 and 0 < st.processing_ns_max <= st.processing_ns
    assert st.mean_processing_us == st.processing_ns / 4 / 1e3
    d = timed.stats.as_dict()
    assert d["meters"][1]["id"] == "toy_min_x" and "ns_per_event" in d["meters"][1]
    # without metering nothing is counted
    plain = Runner(p)
    plain.run_all(ev)
    assert plain.stats.events_in is None and all(x.calls == 0 for x in plain.stats.meters)


def test_run_pipeline_shortcut(toy_registry, events):
    stats = run_pipeline(pipe_of(toy_registry, "toy_pass"), events(np.arange(10)), counts=True)
    assert stats.events_in == 10 and stats.packets == 1


def test_switching_stages_while_running(toy_registry, events):
    p = pipe_of(toy_registry, ("toy_min_x", {"min_x": 8}), "toy_collect", packet_us=500)
    p.disable("toy_min_x")
    ev = events(np.arange(0, 2000, 10))
    runner = Runner(p, counts=True)
    kept = []
    for i, res in enumerate(runner.run(ev)):
        kept.append(len(res.packet))
        if i == 0:
            p.enable("toy_min_x")  # joins at the next packet, set up first
        if i == 1:
            p.disable("toy_collect")
    assert kept[0] == 50 and kept[1:] == [int(np.count_nonzero(ev.x[j : j + 50] >= 8)) for j in (50, 100, 150)]
    assert len(p["toy_min_x"].stage.setups) == 1
    sink = p["toy_collect"].stage
    assert len(sink.items) == 2 and sink.finished == 1  # switched off after two packets, still closed at the end
    m = {x.id: x for x in runner.stats.meters}
    assert m["toy_min_x"].calls == 3 and m["toy_collect"].calls == 2


def test_a_structure_change_that_cannot_run_is_not_applied(toy_registry, events):
    p = pipe_of(toy_registry, "toy_tracker", "toy_parity", packet_us=500)
    runner = Runner(p)
    decisions = 0
    for i, res in enumerate(runner.run(events(np.arange(0, 3000, 10)))):
        decisions += len(res.decisions)
        if i == 1:
            p.disable("toy_tracker")  # the classifier would have nothing to classify
    assert "needs an enabled tracker" in runner.structure_error
    assert decisions == 6  # the previous chain kept running: one object per packet




@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    gaps=st.lists(st.integers(0, 3000), min_size=1, max_size=300),
    chunk=st.integers(1, 120),
    cut=st.one_of(
        st.tuples(st.just("packet_us"), st.integers(1, 5000)), st.tuples(st.just("packet_events"), st.integers(1, 90))
    ),
    min_x=st.integers(0, 16),
)
def test_no_event_is_lost_or_repeated_whatever_the_cutting(toy_registry, events, gaps, chunk, cut, min_x):
    t = np.cumsum(gaps)
    ev = events(t, x=(t * 7) % 16)
    chunks = [RecordingChunk(ev[i : i + chunk]) for i in range(0, len(ev), chunk)]
    p = pipe_of(toy_registry, ("toy_min_x", {"min_x": min_x}), "toy_collect")
    results = list(Runner(p, **{cut[0]: cut[1]}).run(chunks))
    out = Events.concatenate([r.packet.events for r in results], ev.width, ev.height)
    assert out == ev[ev.x >= min_x]
    assert sum(len(r.raw) for r in results) == len(ev)
    spans = [(r.packet.t_start, r.packet.t_end) for r in results]
    assert all(a < b for a, b in spans) and all(b1 <= a2 for (_, b1), (a2, _) in zip(spans, spans[1:]))
    for r in results:  # every event lies in its packet's span
        if len(r.raw):
            assert r.packet.t_start <= r.raw.events.t[0] and r.raw.events.t[-1] < r.packet.t_end
