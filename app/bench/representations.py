"""``evsort bench representations``: windows and representations of object samples, timed beside tonic.

Samples come from an object data set (``evsort dataset make``) or are simulated
(free-falling balls, ROI 60, the paper's ball scene). Per sample, CBW searches the
whole fully-visible span; every representation is then computed on the CBW
window (T = 2500 µs by default). tonic's ``ToAveragedTimesurface``,
``ToVoxelGrid``, ``ToTimesurface`` and ``ToFrame`` run in the same process on the
same windows with the same parameters; event conversion into tonic's structured
arrays happens before timing. tonic's HATS is pure Python per event, so it runs
on the first ``tonic_hats_samples`` samples only, and evsort's HATS row for the
comparison runs on exactly those samples too. Each row is the best of
``repeat`` runs over all its samples; ``cpu_ms_per_sample`` comes from the
process's CPU time (on a shared machine the wall time includes waiting for a core).

With the simulated balls the bench also times a *dense* ball set (``set`` column
``balls_dense``): the same scene with a DVS of lower contrast threshold (0.1),
a 50 µs refractory period and a 3 kHz photoreceptor bandwidth, so a 60x60 sample
holds ~200k events over its fully-visible span (the issue's CBW case) and a
2.5 ms CBW window ~10k events (the representations' case); today's default
simulator gives ~50k and ~2.3k.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Optional

import numpy as np
import typer

from .rows import BenchRow, best_times, emit

__all__ = ["bench_representations", "simulated_samples"]


#: Sensor settings of the dense ball set: ~200k events per 60x60 sample's fully-visible span.
DENSE_SENSOR = {"threshold_on": 0.1, "threshold_off": 0.1, "threshold_sigma": 0.005, "refractory_us": 50.0,
                "cutoff_hz": 3000.0}


def simulated_samples(n: int, *, scene: str = "freefall", roi: int = 60, seed: int = 0, **sensor) -> list:
    """``n`` object samples cut from a simulated recording (their ``fully_visible_us`` set); ``sensor``: scene
    parameters such as :data:`DENSE_SENSOR`."""
    from evsort.datasets.cropping import crop_recording
    from evsort.datasets.synthetic import simulate

    out: list = []
    k = 0
    while len(out) < n:
        rec = simulate(scene=scene, objects=min(n - len(out) + 2, 20), seed=seed + k, frames=False, **sensor)
        out += [s for s in crop_recording(rec, roi, span="in_view") if s.fully_visible_us is not None]
        k += 1
    return out[:n]


def _time(fn: Callable[[], None], repeat: int) -> tuple[float, float]:
    """Best (wall, CPU) seconds of ``fn`` over ``repeat`` runs (the benches' one timer)."""

    def counted() -> int:
        fn()
        return 0

    _, wall, cpu = best_times(counted, max(1, repeat))
    return wall, cpu


def _row(task: str, impl: str, n_samples: int, n_events: int, wall: float, cpu: float, **extra) -> BenchRow:
    return BenchRow(task, impl, n_events, wall, extra={
        "samples": n_samples,
        "events_per_sample": round(n_events / max(n_samples, 1)),
        "ms_per_sample": wall * 1e3 / max(n_samples, 1),
        "cpu_ms_per_sample": cpu * 1e3 / max(n_samples, 1),
        "cpu_ns_per_event": cpu * 1e9 / max(n_events, 1),
        **extra,
    })


def _tonic_array(ev) -> np.ndarray:
    a = np.zeros(len(ev), dtype=[("x", "<i2"), ("y", "<i2"), ("t", "<i8"), ("p", "<i1")])
    a["x"], a["y"], a["t"], a["p"] = ev.x, ev.y, ev.t, ev.p > 0
    return a


def bench_representations(samples: list, *, window_us: int = 2500, repeat: int = 3, tonic: bool = True,
                          tonic_hats_samples: int = 3, hats_tau_us: float = 1000.0,
                          voxel_bins: int = 5, label: str | None = None) -> list[BenchRow]:
    """Time CBW over each sample's fully-visible span, then each representation on the CBW windows.

    Returns rows ``task, implementation, events, seconds, mev_per_s`` with ``samples``,
    ``ms_per_sample``, ``cpu_ms_per_sample``, ``events_per_sample``, ``set`` (``label``) and, on evsort rows that
    have a tonic peer,
    ``speedup_vs_tonic`` (tonic's CPU seconds / evsort's, same samples, same run; ``speedup_vs_tonic_wall``
    the same from wall time).
    """
    from evsort.plugins import representations as R
    from evsort.plugins.windows import cbw, sample_span

    rows: list[BenchRow] = []
    spans = [sample_span(s) for s in samples]
    full = [s.events.time_slice(a, b) for s, (a, b) in zip(samples, spans)]
    n_full = sum(len(e) for e in full)

    def run_cbw():
        for s in samples:
            cbw(s, window_us=window_us)

    run_cbw()  # compile outside the timing
    rows.append(_row("cbw", "evsort", len(samples), n_full, *_time(run_cbw, repeat), window_us=window_us))
    windows = [cbw(s, window_us=window_us).best for s in samples]
    win = [s.events.time_slice(a, b) for s, (a, b) in zip(samples, windows)]
    n_win = sum(len(e) for e in win)
    roi_w, roi_h = samples[0].events.width, samples[0].events.height

    ours: dict[str, Callable] = {
        "histogram": lambda e, w: R.histogram(e),
        "time_surface": lambda e, w: R.time_surface(e, tau_us=hats_tau_us, t_ref=w[1]),
        "recency": lambda e, w: R.recency(e, t_ref=w[1]),
        "voxel_grid": lambda e, w: R.voxel_grid(e, n_bins=voxel_bins, t_start=w[0], t_end=w[1], convention="tonic"),
        "spikes": lambda e, w: R.spikes(e, t_start=w[0], t_end=w[1]),
        "reconstruction": lambda e, w: R.reconstruction(e, t_ref=w[1]),
        "hats": lambda e, w: R.hats(e, tau_us=hats_tau_us, memory_us=window_us),
        "matrixlstm_input": lambda e, w: R.matrixlstm_input(e, t_start=w[0], t_end=w[1]),
    }
    evsort_rows: dict[str, BenchRow] = {}
    for name, fn in ours.items():
        def run(fn=fn):
            for e, w in zip(win, windows):
                fn(e, w)

        run()
        evsort_rows[name] = _row(name, "evsort", len(win), n_win, *_time(run, repeat))
        rows.append(evsort_rows[name])
    if not tonic:
        return _labelled(rows, label)
    try:
        import tonic.functional as T
    except ImportError:  # the bench extra is optional
        return _labelled(rows, label)
    sensor = (roi_w, roi_h, 2)
    arrays = [_tonic_array(e) for e in win]
    peers: dict[str, tuple[Callable, int]] = {
        "histogram": (lambda a, w: T.to_frame_numpy(a, sensor, n_time_bins=1), len(win)),
        "time_surface": (lambda a, w: T.to_timesurface_numpy(a, sensor, dt=w[1] - int(a["t"][0]), tau=hats_tau_us),
                         len(win)),
        "voxel_grid": (lambda a, w: T.to_voxel_grid_numpy(a.copy(), sensor, voxel_bins), len(win)),
        "hats": (lambda a, w: T.to_averaged_timesurface_numpy(a, sensor, 3, 3, window_us, hats_tau_us, "exp"),
                 min(tonic_hats_samples, len(win))),
    }
    for name, (fn, k) in peers.items():
        sub = [(a, w) for a, w in zip(arrays[:k], windows[:k]) if len(a) > 1]
        if not sub:
            continue
        n_sub = sum(len(a) for a, _ in sub)

        def run_peer(fn=fn, sub=sub):
            for a, w in sub:
                fn(a, w)

        wall, cpu = _time(run_peer, 1 if name == "hats" else repeat)
        rows.append(_row(name, "tonic", len(sub), n_sub, wall, cpu))
        if k == len(win):
            mine = evsort_rows[name]
        else:  # same samples as tonic's
            sub_ev = [(e, w) for e, w in zip(win[:k], windows[:k]) if len(e) > 1]

            def run_mine(fn=ours[name], sub_ev=sub_ev):
                for e, w in sub_ev:
                    fn(e, w)

            mine = _row(name, "evsort", len(sub_ev), n_sub, *_time(run_mine, repeat), note="tonic's samples")
            rows.append(mine)
        # CPU time: on a shared machine the wall time also counts the waits for a core
        mine_cpu = mine.extra["cpu_ms_per_sample"] * mine.extra["samples"] / 1e3
        mine.extra["speedup_vs_tonic"] = cpu / mine_cpu if mine_cpu > 0 else float("nan")
        mine.extra["speedup_vs_tonic_wall"] = wall / mine.seconds if mine.seconds > 0 else float("nan")
    return _labelled(rows, label)


def _labelled(rows: list[BenchRow], label: str | None) -> list[BenchRow]:
    if label is not None:
        for r in rows:
            r.extra["set"] = label
    return rows


def load_samples(dataset, n: int, scene: str, seed: int) -> list:
    """``n`` samples with a fully-visible span: from an object data set, or simulated (``balls`` / ``beans``)."""
    from evsort.inspection.errors import ConfigError

    if dataset is not None:
        from evsort.datasets.objects_h5 import open_object_dataset

        out = []
        with open_object_dataset(dataset) as ds:
            for s in ds:
                if s.fully_visible_us is not None and len(s.events):
                    out.append(s)
                if len(out) == n:
                    break
        if not out:
            raise ConfigError(f"{dataset}: no sample with a fully-visible span")
        return out
    scenes = {"balls": ("freefall", 60), "beans": ("conveyor", 90)}
    if scene not in scenes:
        raise ConfigError(f"unknown scene {scene!r}; choose one of {', '.join(scenes)}")
    sim, roi = scenes[scene]
    return simulated_samples(n, scene=sim, roi=roi, seed=seed)


def register(app: typer.Typer) -> None:
    from ..cli.main import bench_app

    @bench_app.command("representations")
    def bench_representations_cmd(
        dataset: Optional[Path] = typer.Option(None, "--dataset", help="Object data set (.h5) to take samples from."),
        samples: int = typer.Option(8, "--samples", "-n", min=1, help="Samples to time."),
        scene: str = typer.Option("balls", "--scene", help="Simulated scene without --dataset: balls or beans."),
        seed: int = typer.Option(0, "--seed", help="Simulation seed."),
        window_us: int = typer.Option(2500, "--window-us", min=1, help="CBW window length T."),
        repeat: int = typer.Option(3, "--repeat", min=1, help="Timed runs; the best counts."),
        tonic: bool = typer.Option(True, "--tonic/--no-tonic", help="Time tonic beside evsort when installed."),
        tonic_hats_samples: int = typer.Option(3, "--tonic-hats-samples", min=1,
                                               help="Samples for tonic's (slow) HATS and evsort's beside it."),
        dense: int = typer.Option(2, "--dense", min=0, help="Samples of the dense ball set (~200k events each; "
                                  "simulated balls only; 0: none)."),
        as_json: bool = typer.Option(False, "--json", help="Rows as a JSON list."),
    ):
        """CBW and every representation per object sample (ms/sample), next to tonic's HATS, voxel grid, time
        surface and frame."""
        chosen = load_samples(dataset, samples, scene, seed)
        rows = bench_representations(chosen, window_us=window_us, repeat=repeat, tonic=tonic,
                                     tonic_hats_samples=tonic_hats_samples,
                                     label=dataset.name if dataset is not None else scene)
        if dataset is None and scene == "balls" and dense:
            heavy = simulated_samples(dense, scene="freefall", roi=60, seed=seed, **DENSE_SENSOR)
            rows += bench_representations(heavy, window_us=window_us, repeat=repeat, tonic=tonic,
                                          tonic_hats_samples=1, label="balls_dense")
        emit(rows, as_json, title="representations (ms_per_sample: wall; cpu_ms_per_sample: this process's CPU)")
