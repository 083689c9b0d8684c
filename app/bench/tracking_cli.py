"""``evsort bench tracking``: tracking speed and quality on simulated scenes with ground truth.

Each scene is simulated (noise and hot pixels on), cleaned by the scene's
background-activity filter, and tracked; the rows report the tracker's own
throughput (filtering excluded) and, in extra columns, the quality figures
against the truth: recall, precision, centre RMS over the fully-visible span,
identity switches and the worst fully-visible-span boundary errors. ``crowded``
is the conveyor with beans strewn over the belt (40 per metre, touching
allowed), tracked with ``split_touching`` and ``object_px`` (oversized clusters are split
into their ON/OFF components, touching objects re-measured from their own components:
``plugins/tracking/_split.py``). The bean scenes measure each centre as the silhouette's centroid
(``centre="silhouette"``, from the chords along the motion); the balls' as their extent's midpoint.

Each evsort row also splits the tracker's CPU time per packet into the sample building at hand-off and
the rest (the packet kernel and its Python call). With ``--peer`` a row of dv-processing's
``features.MeanShiftTracker`` follows on the same filtered packets (a keypoint tracker on a time
surface: no Kalman filter, no ROI samples, so a speed reference only), and the evsort row gets
``x_peer``, its CPU throughput over the peer's.
"""

from __future__ import annotations

import datetime
import json
import time
from pathlib import Path
from typing import Any, Optional

import typer

from .rows import BenchRow, emit

#: Tracker parameters of each scene (the seed paper's: ROI 60 balls / 90 beans; 50 events,
#: or 250 events confirmed in 5 packets; free fall is better served by constant acceleration).
SCENE_TRACKERS: dict[str, dict[str, Any]] = {
    "freefall": {"stc_dt_us": 2000, "tracker": {"roi_size": 60, "min_events": 50, "motion_model": "ca"}},
    # beans are bent and lopsided: their silhouette's centroid is not their extent's midpoint (balls are round)
    "conveyor": {
        "stc_dt_us": 500,
        "tracker": {"roi_size": 90, "min_events": 250, "confirmations": 5, "centre": "silhouette"},
    },
    "crowded": {
        "simulate": ("conveyor", {"beans_per_m": 40.0, "contact": True}),
        "stc_dt_us": 500,
        "tracker": {
            "roi_size": 90,
            "min_events": 250,
            "confirmations": 5,
            "split_touching": True,
            # each track's own outline shares out its neighbours' events: then the silhouette's chords are the
            # bean's own (with boxes a neighbour's arc stretched some of them)
            "touching_partition": "outline",
            "centre": "silhouette",
            "bandwidth_px": 15.0,
            "merge_px": 30.0,
            # the longest bean (17 mm, 68 px) measures under this at any pose; side-by-side pairs exceed it
            "object_px": 72.0,
            # a bean crosses the view in ~80 ms; the shorter tracks are phantoms between neighbours
            "min_lifetime_us": 30000,
        },
    },
}


def simulated(scene: str, objects: int, seed: int, cache: Path | None):
    """(packets after the background-activity filter, truth, events before filtering) of a simulated scene."""
    from evsort.datasets.synthetic import simulate
    from evsort.inspection.io import open_recording, open_writer
    from evsort.inspection.packets import packetize
    from evsort.inspection.stages import StreamContext
    from evsort.plugins.filters.noise import SpatioTemporalFilter

    rec_path = truth = None
    if cache is not None:
        cache.mkdir(parents=True, exist_ok=True)
        rec_path = cache / f"{scene}_{objects}_{seed}.h5"
        truth_path = cache / f"{scene}_{objects}_{seed}.truth.json"
        if rec_path.exists() and truth_path.exists():
            truth = json.loads(truth_path.read_text())
    if truth is None:
        sim_scene, sim_params = SCENE_TRACKERS[scene].get("simulate", (scene, {}))
        rec = simulate(scene=sim_scene, objects=objects, seed=seed, **sim_params)
        truth = rec.truth
        if rec_path is not None:
            with open_writer(rec_path, rec.width, rec.height) as w:
                for c in rec.chunks():
                    w.write(c)
            truth_path.write_text(json.dumps(truth))
            chunks = open_recording(rec_path).chunks()
        else:
            chunks = rec.chunks()
    else:
        chunks = open_recording(rec_path).chunks()
    w, h = truth["sensor"]
    ctx = StreamContext(w, h)
    stc = SpatioTemporalFilter(k=2, dt_us=SCENE_TRACKERS[scene]["stc_dt_us"])
    stc.setup(ctx)
    raw = 0
    packets = []
    for p in packetize(chunks, span_us=500):
        raw += len(p.events)
        packets.append(stc.process(p))
    return packets, truth, raw


def track_packets(scene: str, packets, truth, overrides: dict | None = None, build_cpu: list | None = None):
    """Track ``packets``; return (samples, wall s, CPU s). With ``build_cpu`` (a list), the CPU seconds spent
    building samples at hand-off are appended to it (timed per sample: this run's totals are not the fastest)."""
    from evsort.inspection.stages import StreamContext
    from evsort.plugins.tracking.meanshift import MeanShiftTracker

    params = dict(SCENE_TRACKERS[scene]["tracker"], **(overrides or {}))
    tr = MeanShiftTracker(**params)
    tr.setup(StreamContext(*truth["sensor"]))
    if build_cpu is not None:
        build = tr._build

        def timed_build(*args):
            c = time.thread_time()
            sample = build(*args)
            build_cpu.append(time.thread_time() - c)
            return sample

        tr._build = timed_build
    out = []
    t0, c0 = time.perf_counter(), time.process_time()
    for p in packets:
        out += tr.process(p)
    out += tr.finish()
    return out, time.perf_counter() - t0, time.process_time() - c0


def dv_peer(packets, sensor, bandwidth_px: int, repeat: int) -> tuple[float, float] | None:
    """Best wall and CPU seconds of dv-processing's ``features.MeanShiftTracker`` over ``packets`` (one ``accept`` and
    ``runTracking`` per packet; the conversion into its event stores is not timed), or None without it."""
    try:
        import dv_processing as dv
    except ImportError:
        return None
    from .filters_cli import _dv_store

    stores = [_dv_store(p.events) for p in packets]
    best = best_cpu = float("inf")
    for _ in range(repeat):
        tracker = dv.features.MeanShiftTracker(tuple(sensor), bandwidth_px, datetime.timedelta(microseconds=1000))
        t, c = time.perf_counter(), time.process_time()
        for st in stores:
            tracker.accept(st)
            tracker.runTracking()
        best = min(best, time.perf_counter() - t)
        best_cpu = min(best_cpu, time.process_time() - c)
    return best, best_cpu


def failures(score, truth: dict, object_ids: list[int], worst_px: float = 1.5) -> dict:
    """Which objects a score fails on: truth ids never matched, tracked objects matched to no truth object, and
    matched truth ids whose centre RMS exceeds ``worst_px`` (worst first, with their RMS)."""
    from evsort.inspection.track_eval import truth_objects

    matched_truth = {p["truth_id"] for p in score.per_object}
    matched_tracks = {p["object_id"] for p in score.per_object}
    over = sorted((p for p in score.per_object if not p["rms_px"] <= worst_px), key=lambda p: -p["rms_px"])
    return {
        "missed_truth_ids": sorted(o["id"] for o in truth_objects(truth) if o["id"] not in matched_truth),
        "false_object_ids": sorted(i for i in object_ids if i not in matched_tracks),
        f"over_{worst_px:g}px": [[p["truth_id"], round(p["rms_px"], 2)] for p in over],
    }


def register(app: typer.Typer) -> None:
    from ..cli.main import bench_app

    @bench_app.command("tracking")
    def bench_tracking(
        objects: int = typer.Option(30, "--objects", "-n", min=1, help="Objects per simulated scene."),
        seed: int = typer.Option(1, "--seed", help="Simulation seed."),
        scene: list[str] = typer.Option(["freefall", "conveyor"], "--scene", help="Scenes to run (repeatable)."),
        set_: list[str] = typer.Option([], "--set", help="Tracker parameter override field=value (repeatable)."),
        cache: Optional[Path] = typer.Option(None, "--cache", help="Keep simulated recordings here and reuse them."),
        repeat: int = typer.Option(3, "--repeat", min=1, help="Timed runs; the best counts."),
        peer: bool = typer.Option(False, "--peer", help="Add a row of dv-processing's MeanShiftTracker (speed)."),
        as_json: bool = typer.Option(False, "--json", help="Rows as a JSON list."),
    ):
        """Tracker throughput and quality (recall, precision, centre RMS, identity switches) on simulated scenes."""
        from evsort.inspection.errors import ConfigError
        from evsort.inspection.pipeline import parse_value
        from evsort.inspection.track_eval import score_tracking
        from evsort.plugins.tracking.meanshift import MeanShiftConfig

        overrides = {}
        for s in set_:
            if "=" not in s:
                raise ConfigError(f"--set {s!r}: expected field=value")
            k, v = s.split("=", 1)
            if k not in MeanShiftConfig.model_fields:
                raise ConfigError(
                    f"--set {k}: not a meanshift parameter (known: {', '.join(MeanShiftConfig.model_fields)})"
                )
            overrides[k] = parse_value(v, MeanShiftConfig.model_fields[k].annotation)
        rows = []
        for sc in scene:
            if sc not in SCENE_TRACKERS:
                raise ConfigError(f"unknown scene {sc!r}; choose from {', '.join(SCENE_TRACKERS)}")
            packets, truth, raw = simulated(sc, objects, seed, cache)
            n = sum(len(p.events) for p in packets)
            best = best_cpu = float("inf")
            for _ in range(repeat):
                out, dt, cpu = track_packets(sc, packets, truth, overrides)
                best = min(best, dt)
                best_cpu = min(best_cpu, cpu)
            build_cpu: list[float] = []
            track_packets(sc, packets, truth, overrides, build_cpu)
            per_packet_us = best_cpu / len(packets) * 1e6 if packets else float("nan")
            score = score_tracking(out, truth)
            per_rms = [o["rms_px"] for o in score.per_object]
            rows.append(
                BenchRow(
                    f"track {sc}",
                    "evsort meanshift",
                    n,
                    best,
                    extra={
                        "scene": sc,
                        "recall": score.recall,
                        "precision": score.precision,
                        "rmse_px": score.centre_rms_px,
                        "worst_object_rmse_px": max(per_rms) if per_rms else float("nan"),
                        "id_switches": score.identity_switches,
                        "span_err_ms": max(score.span_start_error_us, score.span_end_error_us) / 1000,
                        "span_start_err_ms": score.span_start_error_us / 1000,
                        "span_end_err_ms": score.span_end_error_us / 1000,
                        "objects": score.truth_objects,
                        # CPU time of this process: on a shared machine wall time includes waiting for a core
                        "cpu_s": best_cpu,
                        "mev_per_cpu_s": n / best_cpu / 1e6 if best_cpu > 0 else float("nan"),
                        # where the time goes: 20 Mev/s at these packets' sizes is n / 20e6 / packets per packet
                        "packets": len(packets),
                        "cpu_us_per_packet": per_packet_us,
                        "sample_build_cpu_us_per_packet": sum(build_cpu) / len(packets) * 1e6 if packets else 0.0,
                        # recording time over tracker time: how many times faster than the camera
                        "realtime_factor": truth["duration_us"] / 1e6 / best,
                        # the per-object view: what to look at when recall, precision or RMS fall short
                        **failures(score, truth, [o.object_id for o in out]),
                    },
                )
            )
            timing = dv_peer(packets, truth["sensor"], 30, repeat) if peer else None
            if timing is not None:
                wall, cpu = timing
                rows.append(
                    BenchRow(
                        f"track {sc}",
                        "dv-processing MeanShiftTracker",
                        n,
                        wall,
                        extra={"scene": sc, "cpu_s": cpu, "mev_per_cpu_s": n / cpu / 1e6 if cpu > 0 else float("nan")},
                    )
                )
                rows[-2].extra["x_peer"] = cpu / best_cpu
        emit(rows, as_json, title="tracking (after the background-activity filter)")
