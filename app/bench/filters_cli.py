"""``evsort bench filters`` and ``evsort bench denoise-roc``.

``bench filters`` simulates a conveyor recording (346×260 by default, ~10 M
events: textured objects and belt specks moving across the sensor, background
activity and hot pixels), cuts it into pipeline packets and times each filter
stage over all of them, best of ``--repeat``. dv-processing's filters run in the
same process over the same events cut into the same packets (its
``BackgroundActivityNoiseFilter`` is the reference for the k = 1 filter; its mask,
region and polarity filters for the others). The hot-pixel mask is the simulated
recording's true set of hot pixels. Event conversion into dv-processing's store
happens before timing.

``bench denoise-roc`` injects noise at known rates into a clean scene, sweeps the
STC filter's ``dt`` and ``k`` and writes ``denoise_roc.csv`` and ``denoise_roc.png``.
"""

from __future__ import annotations

import datetime
import tempfile
import time
from pathlib import Path
from typing import Callable, Optional

import numpy as np
import typer

from .rows import BenchRow, best_times, emit


def _row(task, impl, n, wall, cpu, extra) -> BenchRow:
    return BenchRow(task, impl, n, wall, extra={**extra, "cpu_mev_s": n / cpu / 1e6 if cpu > 0 else float("nan")})


def _packets(events, packet_us: int | None, packet_events: int | None):
    from evsort.inspection.events import RecordingChunk
    from evsort.inspection.packets import packetize

    if packet_events:
        return list(packetize([RecordingChunk(events)], count=packet_events))
    return list(packetize([RecordingChunk(events)], span_us=packet_us, emit_empty=False))


def _run_stages(make: Callable[[], list], packets, context) -> Callable[[], int]:
    def run() -> int:
        stages = make()
        for s in stages:
            s.setup(context)
        kept = 0
        for pk in packets:
            for s in stages:
                pk = s.process(pk)
            kept += len(pk.events)
        run.kept = kept
        return sum(len(p.events) for p in packets)

    run.kept = 0
    return run


def _dv_store(events):
    import dv_processing as dv

    store = dv.EventStore()
    push = store.push_back
    for t, x, y, p in zip(events.t.tolist(), events.x.tolist(), events.y.tolist(), (events.p > 0).tolist()):
        push(t, x, y, p)
    return store


def _run_dv(make: Callable[[], object], slices) -> Callable[[], int]:
    def run() -> int:
        f = make()
        kept = 0
        n = 0
        for sl in slices:
            f.accept(sl)
            out = f.generateEvents()
            kept += out.size()
            n += sl.size()
        run.kept = kept
        return n

    run.kept = 0
    return run


def _cuts(events, packet_us: int | None, packet_events: int | None, chunk_events: int | None) -> list[tuple[str, list]]:
    """The packet cuttings to measure: by time (the pipeline's default) and/or by count."""
    cuts = []
    if packet_events:
        cuts.append((f"{packet_events} ev packets", _packets(events, None, packet_events)))
    elif packet_us:
        cuts.append((f"{packet_us} us packets", _packets(events, packet_us, None)))
    if chunk_events:
        cuts.append((f"{chunk_events} ev chunks", _packets(events, None, chunk_events)))
    return cuts


def filters_rows(n_events: int = 10_000_000, *, width: int = 346, height: int = 260, packet_us: int | None = 500,
                 packet_events: int | None = None, chunk_events: int | None = 1_000_000, repeat: int = 3,
                 dt_us: int = 2000, peers: bool = True, all_cuts_for_all: bool = False,
                 progress: Callable[[str], None] = lambda s: None) -> list[BenchRow]:
    """Time every filter stage (and dv-processing's counterparts) on a simulated conveyor recording.

    Every task runs on the first cut (packets of ``packet_us`` µs or ``packet_events``
    events); the headline tasks also on chunks of ``chunk_events`` events (the size a
    reader hands out), where the per-packet Python overhead no longer hides the kernels.
    """
    from evsort.inspection.stages import StreamContext
    from evsort.plugins.filters import (
        BitShiftSubsample,
        HotPixelFilter,
        HotPixelMask,
        PolaritySelect,
        RefractoryFilter,
        RegionOfInterest,
        SpatioTemporalFilter,
    )

    from .denoise_roc import HOT, conveyor_recording

    progress(f"simulating a {width}x{height} conveyor recording of {n_events:,} events")
    rec = conveyor_recording(n_events, width, height)
    ev = rec.events
    hot_xy = np.unique(np.stack([ev.x[rec.labels == HOT], ev.y[rec.labels == HOT]], axis=1), axis=0)
    tmp = tempfile.TemporaryDirectory(prefix="evsort-bench-")
    mask_path = Path(tmp.name) / "hot.json"
    mask = HotPixelMask(width, height, hot_xy, method="simulated hot pixels")
    mask.save(mask_path)
    cuts = _cuts(ev, packet_us, packet_events, chunk_events)
    ctx = StreamContext(width, height, "simulated conveyor", packet_us)
    m = str(mask_path)
    roi = dict(x0=width // 8, y0=height // 8, x1=width - width // 8 - 1, y1=height - height // 8 - 1)
    headline = {"hot_pixels+stc k=2", "stc k=2", "stc k=1", "hot_pixels+stc k=1"}
    tasks = [
        (
            "hot_pixels+stc k=2",
            lambda: [SpatioTemporalFilter(k=2, dt_us=dt_us, hot_pixel_mask=m)],
            "fused: stc with hot_pixel_mask",
        ),
        ("hot_pixels+stc k=2", lambda: [HotPixelFilter(mask=m), SpatioTemporalFilter(k=2, dt_us=dt_us)], "two stages"),
        ("stc k=2", lambda: [SpatioTemporalFilter(k=2, dt_us=dt_us)], ""),
        ("hot_pixels+stc k=1", lambda: [SpatioTemporalFilter(k=1, dt_us=dt_us, hot_pixel_mask=m)], "fused"),
        ("stc k=1", lambda: [SpatioTemporalFilter(k=1, dt_us=dt_us)], "own-time map"),
        ("stc k=2 same polarity", lambda: [SpatioTemporalFilter(k=2, dt_us=dt_us, same_polarity=True)], ""),
        ("stc k=3 r=2", lambda: [SpatioTemporalFilter(k=3, radius=2, dt_us=dt_us)], ""),
        ("hot_pixels", lambda: [HotPixelFilter(mask=m)], ""),
        ("refractory 1000 us", lambda: [RefractoryFilter(period_us=1000)], ""),
        ("roi rectangle", lambda: [RegionOfInterest(**roi)], ""),
        ("polarity on", lambda: [PolaritySelect(keep="on")], ""),
        ("subsample >>1", lambda: [BitShiftSubsample(shift=1)], ""),
    ]
    rows: list[BenchRow] = []
    for ci, (cut, packets) in enumerate(cuts):
        common = {"cut": cut, "packets": len(packets), "sensor": f"{width}x{height}"}
        for task, make, note in tasks:
            if ci and not all_cuts_for_all and task not in headline:
                continue
            progress(f"evsort {task} {note} ({cut})")
            _run_stages(make, packets[:2], ctx)()  # load the compiled kernels outside the timing
            run = _run_stages(make, packets, ctx)
            n, wall, cpu = best_times(run, repeat)
            rows.append(_row(task, "evsort", n, wall, cpu, {**common, "kept": run.kept, "note": note}))
    if peers:
        rows += _dv_rows(ev, mask, cuts, width, height, dt_us, roi, repeat, headline, all_cuts_for_all, progress)
    # speed-up against dv-processing's BackgroundActivityNoiseFilter on the same cut (the reference)
    ref = {r.extra["cut"]: r for r in rows if r.implementation == "dv-processing" and r.task == "stc k=1"}
    for r in rows:
        if r.implementation == "evsort" and r.extra["cut"] in ref:
            r.extra["x_dv_ba"] = r.mev_per_s / ref[r.extra["cut"]].mev_per_s
            r.extra["cpu_x_dv_ba"] = r.extra["cpu_mev_s"] / ref[r.extra["cut"]].extra["cpu_mev_s"]
    tmp.cleanup()
    return rows


def _dv_rows(ev, mask, cuts, width, height, dt_us, roi, repeat, headline, all_cuts_for_all, progress) -> list[BenchRow]:
    try:
        import dv_processing as dv
    except ImportError:
        progress("dv-processing is not installed: no peer rows")
        return []
    progress("converting the events into a dv-processing EventStore (not timed)")
    store = _dv_store(ev)
    dv_mask = np.ascontiguousarray(~mask.as_image()).astype(np.uint8) * 255
    dur = datetime.timedelta(microseconds=dt_us)

    class _Serial:
        """dv's EventFilterChain does not take an EventMaskFilter: run the two one after the other."""

        def __init__(self, *filters):
            self.filters = filters
            self._out = None

        def accept(self, store):
            self._out = store

        def generateEvents(self):  # noqa: N802 - dv-processing's name
            out = self._out
            for f in self.filters:
                f.accept(out)
                out = f.generateEvents()
            return out

    def ba():
        return dv.noise.BackgroundActivityNoiseFilter((width, height), dur)

    peer_tasks = [
        ("stc k=1", ba, "BackgroundActivityNoiseFilter"),
        (
            "hot_pixels+stc k=1",
            lambda: _Serial(dv.EventMaskFilter(dv_mask), ba()),
            "EventMaskFilter then BackgroundActivityNoiseFilter",
        ),
        ("hot_pixels", lambda: dv.EventMaskFilter(dv_mask), "EventMaskFilter"),
        (
            "roi rectangle",
            lambda: dv.EventRegionFilter((roi["x0"], roi["y0"], roi["x1"] - roi["x0"] + 1, roi["y1"] - roi["y0"] + 1)),
            "EventRegionFilter",
        ),
        ("polarity on", lambda: dv.EventPolarityFilter(True), "EventPolarityFilter"),
    ]
    rows = []
    for ci, (cut, packets) in enumerate(cuts):
        # the same events per packet: slice the store by the packets' event counts
        starts = np.cumsum([0] + [len(p.events) for p in packets[:-1]])
        slices = [store.slice(int(i), len(p.events)) for i, p in zip(starts, packets)]
        common = {"cut": cut, "packets": len(packets), "sensor": f"{width}x{height}"}
        for task, make, note in peer_tasks:
            if ci and not all_cuts_for_all and task not in headline:
                continue
            progress(f"dv-processing {task} ({cut})")
            run = _run_dv(make, slices)
            n, wall, cpu = best_times(run, repeat)
            rows.append(_row(task, "dv-processing", n, wall, cpu, {**common, "kept": run.kept, "note": note}))
    return rows


def register(app: typer.Typer) -> None:
    from ..cli import main

    @main.bench_app.command("filters")
    def bench_filters(
        events: int = typer.Option(10_000_000, "--events", "-n", help="Events in the simulated recording."),
        packet_us: int = typer.Option(500, "--packet-us", help="Packet span in µs."),
        packet_events: Optional[int] = typer.Option(
            None, "--packet-events", help="Cut packets by event count instead."
        ),
        chunk_events: int = typer.Option(
            1_000_000, "--chunk-events", help="Also time the headline filters on chunks of N events (0: don't)."
        ),
        all_cuts: bool = typer.Option(False, "--all-cuts", help="Time every filter on every cut."),
        repeat: int = typer.Option(3, "--repeat", help="Best of this many runs."),
        dt_us: int = typer.Option(2000, "--dt-us", help="STC/BA support window (µs)."),
        no_peers: bool = typer.Option(False, "--no-peers", help="Skip dv-processing."),
        as_json: bool = typer.Option(False, "--json", help="Print rows as JSON."),
    ):
        """Filter throughput on a simulated 346x260 conveyor recording, next to dv-processing."""
        import sys

        from evsort.inspection.errors import ConfigError

        if events < 1000:
            raise ConfigError(f"--events must be at least 1000, got {events}")
        if packet_us <= 0 or (packet_events is not None and packet_events <= 0) or chunk_events < 0:
            raise ConfigError("packet size must be positive")
        say = (lambda s: print(s, file=sys.stderr, flush=True)) if not as_json else (lambda s: None)
        rows = filters_rows(events, packet_us=packet_us, packet_events=packet_events, chunk_events=chunk_events or None,
                            repeat=repeat, dt_us=dt_us, peers=not no_peers, all_cuts_for_all=all_cuts, progress=say)
        emit(rows, as_json, title="filters (simulated conveyor, one core)")

    @main.bench_app.command("denoise-roc")
    def bench_denoise_roc(
        out_dir: Path = typer.Option(Path("."), "--out-dir", "-o", help="Where denoise_roc.csv and .png go."),
        scene: str = typer.Option(
            "edges", "--scene", help="Clean scene: edges (in-process), or the simulator's conveyor / freefall."
        ),
        objects: int = typer.Option(3, "--objects", help="Objects in a simulator scene."),
        duration_ms: int = typer.Option(500, "--duration-ms", help="Length of the edges scene."),
        noise_hz: str = typer.Option("1,5", "--noise-hz", help="Comma-separated noise rates, Hz per pixel."),
        dts: str = typer.Option(
            "100,200,500,1000,2000,5000,10000,20000", "--dt-us", help="Comma-separated dt values (µs)."
        ),
        ks: str = typer.Option("1,2,3", "--k", help="Comma-separated k values."),
        radius: int = typer.Option(1, "--radius", help="Neighbourhood radius."),
        seed: int = typer.Option(0, "--seed", help="Random seed of scene and noise."),
        as_json: bool = typer.Option(False, "--json", help="Print rows as JSON."),
    ):
        """ROC of the STC filter: TPR/FPR over dt and k at known noise rates (CSV + PNG)."""
        from evsort.inspection.errors import ConfigError

        from . import denoise_roc as roc

        def ints(s, what):
            try:
                v = [int(float(a)) for a in s.split(",") if a.strip()]
            except ValueError:
                raise ConfigError(f"--{what}: expected comma-separated numbers, got {s!r}") from None
            if not v or min(v) <= 0:
                raise ConfigError(f"--{what}: values must be positive, got {s!r}")
            return v

        try:
            rates = [float(a) for a in noise_hz.split(",") if a.strip()]
        except ValueError:
            raise ConfigError(f"--noise-hz: expected comma-separated numbers, got {noise_hz!r}") from None
        if not rates or min(rates) <= 0:
            raise ConfigError("--noise-hz: rates must be positive")
        dt_list, k_list = ints(dts, "dt-us"), ints(ks, "k")
        if max(k_list) > (2 * radius + 1) ** 2 - 1:
            raise ConfigError(f"--k: k up to {(2 * radius + 1) ** 2 - 1} for radius {radius}")
        out_dir.mkdir(parents=True, exist_ok=True)
        if scene not in ("edges", "conveyor", "freefall"):
            raise ConfigError(f"--scene: one of edges, conveyor, freefall; got {scene!r}")
        if objects < 1 or duration_ms < 1:
            raise ConfigError("--objects and --duration-ms must be positive")
        clean = roc.clean_scene(scene, duration_us=duration_ms * 1000, objects=objects, seed=seed)
        t0 = time.perf_counter()
        points = roc.sweep(clean, rates, dt_list, k_list, radius=radius, seed=seed + 1)
        seconds = time.perf_counter() - t0
        csv_path = roc.write_csv(points, out_dir / "denoise_roc.csv")
        png_path = roc.plot(points, out_dir / "denoise_roc.png")
        per = seconds / max(len(points), 1)
        rows = [BenchRow(f"roc noise={pt.noise_hz:g}Hz k={pt.k} dt={pt.dt_us}us", "evsort", pt.signal + pt.noise, per,
                         extra={"tpr": pt.tpr, "fpr": pt.fpr}) for pt in points]
        emit(rows, as_json, title=f"denoise ROC, {scene} scene (wrote {csv_path}, {png_path})")
