"""``evsort bench pipeline``: the whole sorting pipeline's figures.

Real-time factor, latency, eject timing, memory, Dask scaling.

Every row times a whole process (``evsort classify`` started as a subprocess,
start-up included) on one core (``taskset`` to CPU 0 when available,
``NUMBA_NUM_THREADS=1``), with the scene's preset and its HATS + linear SVM
model (the bundled demo models unless ``--model-dir`` says otherwise):

* ``pipeline-<scene>-warm``: the same in this process after a first run (start-up
  excluded: what a running line sees), best of 3;
* ``pipeline-<scene>``: a bundled demo recording; ``real_time_factor`` = stream
  duration / the whole process's wall time, ``real_time_factor_no_startup`` = stream
  duration / the recording's own task time (``startup_s`` is the difference: a
  recording of a few seconds cannot reach 20× while the interpreter and numba take
  ~1 s to start); ``processing_latency_p99_us``, ``eject_error_abs_max_us``
  (predicted − true crossing of the preset's line, 100 px past the view; the
  ``eject_error_first_*`` figures are the first decisions', before the sorter's
  refinement from the tracker's later states, ``revised_objects`` how many it revised);
* ``startup-<scene>``: where a fresh process's start-up goes (bare interpreter,
  numba import, building the pipeline, the first run's extra over the second);
* ``stages-<scene>``: seconds per stage of a warm run (reader, filters, tracker,
  window, representation, classifier, sorter, the runner itself);
* ``latency-<scene>``: where each decision's processing latency goes, warm (CPU
  time per part, p50/p99: the hand-off packet's filters, the tracker's call — its
  tracking plus building the samples it hands on, against ``tracker_per_packet_us``
  —, objects handed on earlier in the same packet, each stage after the tracker,
  the runner's object summary, the garbage collector);
* ``pipeline-dense-conveyor``: a dense conveyor recording (``--dense FILE``, or one
  simulated with the belt background on and cached in ``--work``);
* ``memory-10x``: the conveyor demo and the same repeated 10× end to end; ``peak_ratio``;
* ``dask-2-vs-1``: ``--recordings`` copies on a LocalCluster of 1 and of 2 workers;
  ``speedup`` warm (every worker has run a task; the fastest of 3 jobs), ``speedup_cold`` with the cluster's
  start-up and the workers' first tasks, and per run the CPU of the client process
  (client and in-process scheduler), of the workers and of the tasks.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import typer

from .rows import BenchRow, emit


def _one_core_cmd(args: list[str]) -> list[str]:
    if shutil.which("taskset"):
        return ["taskset", "-c", "0", *args]
    return args


def _env() -> dict:
    return dict(os.environ, NUMBA_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")


_PEAK = (
    "import resource, subprocess, sys, json; p = subprocess.run(sys.argv[1:]); "
    "u = resource.getrusage(resource.RUSAGE_CHILDREN); "
    "print(json.dumps({'rc': p.returncode, 'peak_kib': u.ru_maxrss, 'cpu_s': u.ru_utime + u.ru_stime}), "
    "file=sys.stderr)"
)


def classify_process(recordings: list[Path], config: str, model: Path, out: Path) -> dict:
    """``evsort classify`` as a whole process on one core: wall seconds, peak RSS (MiB), its JSON summary."""
    cmd = [
        sys.executable,
        "-c",
        _PEAK,
        sys.executable,
        "-m",
        "evsort.app",
        "classify",
        *map(str, recordings),
        "--config",
        config,
        "--model",
        str(model),
        "--out",
        str(out),
        "--json",
    ]
    t0 = time.perf_counter()
    p = subprocess.run(_one_core_cmd(cmd), env=_env(), capture_output=True, text=True)
    wall = time.perf_counter() - t0
    peak = json.loads(p.stderr.strip().splitlines()[-1])
    if peak["rc"] not in (0,):
        raise RuntimeError(f"evsort classify failed ({peak['rc']}): {p.stderr[-2000:]}")
    return {"wall_s": wall, "cpu_s": peak["cpu_s"], "peak_mib": peak["peak_kib"] / 1024,
            "summary": json.loads(p.stdout)}


def warm_run(recording: Path, config: str, model: Path, repeat: int = 3) -> dict:
    """The pipeline in this process after a first run (imports, numba caches, model loaded): best of ``repeat``.

    What a running sorting line sees once started; the whole-process rows add the start-up.
    """
    from evsort.inspection.batch import classify_recording, prepare_pipeline

    spec = prepare_pipeline(config, (), model).to_spec()
    classify_recording(str(recording), spec)
    best, best_cpu = None, None
    for _ in range(repeat):
        c0 = time.process_time()
        res = classify_recording(str(recording), spec)
        cpu = time.process_time() - c0
        if best is None or res.wall_s < best.wall_s:
            best = res
        best_cpu = cpu if best_cpu is None else min(best_cpu, cpu)
    lat = sorted(r["processing_latency_us"] for r in best.rows if r["processing_latency_us"] is not None)
    p50, p99 = _quantile(lat, 0.5), _quantile(lat, 0.99)
    return {
        "wall_s": best.wall_s,
        "cpu_s": best_cpu,
        "duration_s": best.duration_us / 1e6,
        "events": best.events,
        "processing_latency_p50_us": p50,
        "processing_latency_p99_us": p99,
        "processing_latency_max_us": lat[-1] if lat else None,
    }


def _score(out: Path, truth: Path, config: str) -> dict:
    """Eject-time error of the results (refined) and of the first decisions, and how many were revised."""
    from ..cli.sorting_cli import score_results

    sc = score_results(out, truth, config, None)
    e, f = sc.eject_time_error_us, sc.first_eject_time_error_us
    return {
        "eject_error_abs_max_us": e["abs_max"],
        "eject_error_abs_p99_us": e["abs_p99"],
        "eject_error_abs_mean_us": e["abs_mean"],
        "eject_error_first_abs_max_us": f["abs_max"],
        "eject_error_first_abs_mean_us": f["abs_mean"],
        "revised_objects": sc.revised,
    }


def _rtf(duration_s: float, process: dict) -> dict:
    """Real-time factor of the whole process and of the work alone (start-up = the difference), by wall time and,
    for a loaded machine where wall time includes waiting for a core, by the process's CPU time."""
    wall, cpu = process["wall_s"], process.get("cpu_s")
    work = process["summary"].get("wall_s") or 0.0
    return {
        "real_time_factor": duration_s / wall if wall else None,
        "real_time_factor_no_startup": duration_s / work if work else None,
        "startup_s": wall - work,
        "work_s": work,
        "cpu_s": cpu,
        "real_time_factor_cpu": duration_s / cpu if cpu else None,
    }


_STARTUP = r"""
import json, sys, time
t0 = time.perf_counter()
import numba  # noqa: F401
t1 = time.perf_counter()
from evsort.inspection.batch import classify_recording, prepare_pipeline
spec = prepare_pipeline(sys.argv[1], (), sys.argv[2]).to_spec()
t2 = time.perf_counter()
classify_recording(sys.argv[3], spec)
t3 = time.perf_counter()
classify_recording(sys.argv[3], spec)
t4 = time.perf_counter()
print(json.dumps({"numba_import_s": t1 - t0, "pipeline_build_s": t2 - t1, "first_run_s": t3 - t2,
                  "second_run_s": t4 - t3}))
"""


def startup_profile(recording: Path, config: str, model: Path) -> dict:
    """Where a fresh process's start-up goes (one core): bare interpreter, numba import, building the pipeline
    (stage imports, model file), and the first run's extra over a second one (kernels loaded, first calls)."""
    t0 = time.perf_counter()
    subprocess.run(_one_core_cmd([sys.executable, "-c", "pass"]), env=_env(), check=True)
    bare = time.perf_counter() - t0
    p = subprocess.run(
        _one_core_cmd([sys.executable, "-c", _STARTUP, config, str(model), str(recording)]),
        env=_env(), capture_output=True, text=True, check=True,
    )
    d = json.loads(p.stdout.strip().splitlines()[-1])
    d["python_start_s"] = bare
    d["first_run_extra_s"] = d["first_run_s"] - d["second_run_s"]
    return d


def stage_profile(recording: Path, config: str, model: Path) -> dict:
    """Seconds per stage of a warm run (the runner's ``perf`` meters), with reading and the runner's own share."""
    from evsort.inspection.batch import prepare_pipeline
    from evsort.inspection.io import open_recording
    from evsort.inspection.runner import Runner

    pipe = prepare_pipeline(config, (), model)
    for _ in range(2):  # the first run loads kernels and warms caches
        runner = Runner(pipe, perf=True)
        c0 = time.process_time()
        with open_recording(recording) as r:
            runner.run_all(r)
        cpu = time.process_time() - c0
    out = {m.id: m.ns / 1e9 for m in runner.stats.meters}
    out["(consumer)"] = runner.stats.consumer_ns / 1e9
    out["total_s"] = runner.stats.wall_s
    out["total_cpu_s"] = cpu
    out["objects"] = runner.stats.decisions
    return out


def _quantile(values: list[float], q: float) -> float | None:
    """The ``q`` quantile by nearest rank (as the summaries' p50/p99), None for no values."""
    v = sorted(values)
    return v[min(len(v) - 1, int(round(q * (len(v) - 1))))] if v else None


def latency_profile(recording: Path, config: str, model: Path, repeat: int = 3) -> dict:
    """Where each decision's processing latency goes, warm (``Runner(perf=True)``'s ``latency_parts``).

    The parts are CPU time of the runner's thread (``time.thread_time_ns``: a loaded
    machine does not inflate them), the latency itself is wall time as the sorter
    states it. Per part p50 and p99 over the decisions of ``repeat`` runs after a
    first one; ``tracker_per_packet_us`` is the tracker's mean over all packets, so
    ``tracker`` minus it is the building of the handed-on samples.
    """
    from evsort.inspection.batch import prepare_pipeline
    from evsort.inspection.io import open_recording
    from evsort.inspection.runner import Runner

    pipe = prepare_pipeline(config, (), model)
    tracker = next(s.id for s in pipe.enabled_steps() if s.kind.value == "tracker")
    parts: list[dict] = []
    per_packet = []
    for k in range(repeat + 1):
        runner = Runner(pipe, perf=True, perf_clock=time.thread_time_ns)
        with open_recording(recording) as r:
            runner.run_all(r)
        if k == 0:
            continue  # the first run loads kernels and warms caches
        parts += runner.stats.latency_parts
        m = runner.stats.meter(tracker)
        per_packet.append(m.ns / m.calls / 1e3 if m is not None and m.calls else float("nan"))
    out: dict = {"decisions": len(parts), "clock": "thread CPU time; latency wall", "tracker": tracker,
                 "tracker_per_packet_us": min(per_packet) if per_packet else None}
    keys = [k for k in (parts[0] if parts else {}) if k not in ("object_id", "processing_latency_us")]
    lat = [p["processing_latency_us"] for p in parts if p["processing_latency_us"] is not None]
    out["processing_latency_p50_us"] = _quantile(lat, 0.5)
    out["processing_latency_p99_us"] = _quantile(lat, 0.99)
    for key in keys:
        vals = [p[key] / 1e3 for p in parts]
        out[f"{key}_p50_us"] = _quantile(vals, 0.5)
        out[f"{key}_p99_us"] = _quantile(vals, 0.99)
    cpu = [sum(p[k] for k in keys if k != "gc") / 1e3 for p in parts]
    out["cpu_to_decision_p50_us"] = _quantile(cpu, 0.5)
    out["cpu_to_decision_p99_us"] = _quantile(cpu, 0.99)
    return out


def repeated_recording(src: Path, dst: Path, times: int) -> Path:
    """``src`` played ``times`` times end to end (events and frames shifted in time), written to ``dst``."""
    from evsort.inspection.events import RecordingChunk
    from evsort.inspection.io import open_recording, open_writer

    with open_recording(src) as r:
        info = r.info
        dur = (info.duration_us or 0) + 1000
        with open_writer(dst, info.width, info.height) as w:
            for k in range(times):
                with open_recording(src) as rr:
                    for ch in rr.chunks():
                        ev = ch.events
                        shifted = type(ev)(ev.t + k * dur, ev.x, ev.y, ev.p, ev.width, ev.height)
                        frames = ch.frames
                        if frames is not None and len(frames):
                            frames = type(frames)(frames.t + k * dur, frames.images)
                        w.write(RecordingChunk(shifted, frames=frames))
    return dst


def dense_conveyor(work: Path, seconds: float) -> Path:
    """A dense conveyor recording (belt background on), simulated once and cached."""
    out = work / f"dense_conveyor_{seconds:g}s.aedat4"
    if not out.exists():
        n = max(1, int(seconds / 0.06))
        subprocess.run(
            [
                sys.executable,
                "-m",
                "evsort.app",
                "simulate",
                "--scene",
                "conveyor",
                "-n",
                str(n),
                "--seed",
                "7",
                "--out",
                str(out),
                "-q",
                "-p",
                "belt_every=1",
                "-p",
                "belt_contrast=0.08",
                "-p",
                "belt_specks_per_kpx=3",
            ],
            check=True,
            env=_env(),
        )
    return out


def _dask_job(recs: list[Path], spec: dict, out: Path, cluster, n: int) -> dict:
    """One BatchJob on ``cluster``: wall, CPU of this process (client + in-process scheduler), of the workers'
    processes, and of the tasks themselves (their ``cpu_s``: pipeline build, set-up, reading, stages)."""
    from dask.distributed import Client

    from evsort.inspection.batch import BatchJob

    with Client(cluster) as probe:
        before = probe.run(time.process_time)
        t0, c0 = time.perf_counter(), time.process_time()
        results = BatchJob(recs, spec, out, engine="dask", scheduler=cluster.scheduler_address, jobs=n).run()
        wall, client_cpu = time.perf_counter() - t0, time.process_time() - c0
        after = probe.run(time.process_time)
    return {
        "wall_s": wall,
        "client_cpu_s": client_cpu,
        "worker_cpu_s": sum(after[w] - before[w] for w in after),
        "task_cpu_s": sum(r.cpu_s for r in results),
        "task_wall_s": sum(r.wall_s for r in results),
    }


def dask_speedup(recs: list[Path], config: str, model: Path, repeat: int = 3) -> dict:
    """1 vs 2 local workers on ``recs``: cold (cluster start-up and each worker's first task included) and warm
    (each worker has run a task: imports done, kernels loaded, as on a cluster in use; the fastest of ``repeat``
    jobs), with the CPU accounting that says where the rest of the time goes."""
    from evsort.inspection.batch import local_cluster, prepare_pipeline

    spec = prepare_pipeline(config, (), model).to_spec()
    out: dict = {}
    for n in (1, 2):
        t0 = time.perf_counter()
        with local_cluster(n) as cl:  # the cluster `evsort classify --engine dask` starts
            started = time.perf_counter() - t0
            cold = _dask_job(recs, spec, recs[0].parent / f"dask{n}.csv", cl, n)
            # the fastest of `repeat` warm jobs counts, as in the other benches: one job is a few tenths of a
            # second, so a single scheduling hiccup of ~50 ms would move the ratio by 0.1
            warm = min(
                (_dask_job(recs, spec, recs[0].parent / f"dask{n}.csv", cl, n) for _ in range(repeat)),
                key=lambda d: d["wall_s"],
            )
        out[f"cold_{n}"] = {"cluster_start_s": started, **cold}
        out[f"warm_{n}"] = warm
    r = lambda d: {k: round(v, 3) for k, v in d.items()}  # noqa: E731
    return {
        "one_worker_s": out["warm_1"]["wall_s"],
        "two_workers_s": out["warm_2"]["wall_s"],
        "speedup": out["warm_1"]["wall_s"] / out["warm_2"]["wall_s"],
        "speedup_cold": (out["cold_1"]["cluster_start_s"] + out["cold_1"]["wall_s"])
        / (out["cold_2"]["cluster_start_s"] + out["cold_2"]["wall_s"]),
        **{k: r(v) for k, v in out.items()},
    }


def register(app: typer.Typer) -> None:
    from ..cli.main import bench_app

    @bench_app.command("pipeline")
    def bench_pipeline(
        model_dir: Path | None = typer.Option(
            None, "--model-dir", help="Folder with beans_hats_svm / balls_hats_svm models (default: the bundled ones)."
        ),
        dense: Path | None = typer.Option(
            None, "--dense", help="A dense conveyor recording (default: simulate one into --work)."
        ),
        dense_s: float = typer.Option(10.0, "--dense-s", help="Length of the simulated dense recording, s."),
        work: Path | None = typer.Option(
            None, "--work", help="Scratch folder (recordings, results; default: the user cache's bench/pipeline)."
        ),
        recordings: int = typer.Option(4, "--recordings", help="Recordings in the Dask comparison."),
        skip: list[str] = typer.Option(
            [], "--skip", help="Leave out rows: demo, profile, dense, memory, dask (repeatable)."
        ),
        as_json: bool = typer.Option(False, "--json", help="Rows as a JSON list."),
    ):
        """Whole-pipeline figures (HATS + SVM): real-time factor, processing latency, eject-time error, memory, Dask."""
        from evsort.datasets import demo
        from evsort.inspection.sorting_sim import load_truth

        if work is None:  # not the current folder: a bench run from a checkout must not leave files in it
            from evsort.inspection.user_dirs import user_cache_dir

            work = user_cache_dir() / "bench" / "pipeline"
        work.mkdir(parents=True, exist_ok=True)

        def model_of(scene):
            if model_dir is None:
                return demo.model_path(scene)
            return model_dir / Path(demo.MODELS[scene]).name

        rows = []
        for scene in demo.names() if "demo" not in skip else ():
            rec = demo.path(scene)
            out = work / f"{scene}.csv"
            r = classify_process([rec], scene, model_of(scene), out)
            s = r["summary"]
            dur = load_truth(demo.truth_path(scene))["duration_us"] / 1e6
            rows.append(
                BenchRow(
                    f"pipeline-{scene}",
                    "evsort",
                    s["events"],
                    r["wall_s"],
                    extra={
                        **_rtf(dur, r),
                        "objects": s["objects"],
                        "peak_mib": r["peak_mib"],
                        "processing_latency_p50_us": s["processing_latency_us"]["p50"],
                        "processing_latency_p99_us": s["processing_latency_us"]["p99"],
                        "stream_latency_p99_us": s["stream_latency_us"]["p99"],
                        **_score(out, demo.truth_path(scene), scene),
                    },
                )
            )
            if "profile" not in skip:
                rows.append(
                    BenchRow(f"startup-{scene}", "evsort", 0, 0.0, extra=startup_profile(rec, scene, model_of(scene)))
                )
                prof = stage_profile(rec, scene, model_of(scene))
                rows.append(BenchRow(f"stages-{scene}", "evsort", s["events"], prof["total_s"], extra=prof))
                lat = latency_profile(rec, scene, model_of(scene))
                rows.append(BenchRow(f"latency-{scene}", "evsort", lat["decisions"], 0.0, extra=lat))
            w = warm_run(rec, scene, model_of(scene))
            rows.append(
                BenchRow(
                    f"pipeline-{scene}-warm",
                    "evsort",
                    w["events"],
                    w["wall_s"],
                    extra={
                        "real_time_factor": w["duration_s"] / w["wall_s"],
                        "real_time_factor_cpu": w["duration_s"] / w["cpu_s"] if w["cpu_s"] else None,
                        "processing_latency_p50_us": w["processing_latency_p50_us"],
                        "processing_latency_p99_us": w["processing_latency_p99_us"],
                        "processing_latency_max_us": w["processing_latency_max_us"],
                    },
                )
            )
        if "dense" not in skip:
            rec = dense or dense_conveyor(work, dense_s)
            r = classify_process([rec], "conveyor", model_of("conveyor"), work / "dense.csv")
            s = r["summary"]
            from evsort.inspection.io import open_recording

            with open_recording(rec) as rd:
                dur = (rd.info.duration_us or 0) / 1e6
            if not dur and s["real_time_factor"]:  # the header did not say: the span the run covered
                dur = s["real_time_factor"] * s["wall_s"]
            rows.append(
                BenchRow(
                    "pipeline-dense-conveyor",
                    "evsort",
                    s["events"],
                    r["wall_s"],
                    extra={
                        **_rtf(dur, r),
                        "events_per_s_stream": s["events"] / dur if dur else None,
                        "objects": s["objects"],
                        "peak_mib": r["peak_mib"],
                        "processing_latency_p50_us": s["processing_latency_us"]["p50"],
                        "processing_latency_p99_us": s["processing_latency_us"]["p99"],
                    },
                )
            )
        if "memory" not in skip:
            long = work / "conveyor_x10.aedat4"
            if not long.exists():
                repeated_recording(demo.path("conveyor"), long, 10)
            one = classify_process([demo.path("conveyor")], "conveyor", model_of("conveyor"), work / "m1.csv")
            ten = classify_process([long], "conveyor", model_of("conveyor"), work / "m10.csv")
            rows.append(
                BenchRow(
                    "memory-10x",
                    "evsort",
                    ten["summary"]["events"],
                    ten["wall_s"],
                    extra={
                        "peak_mib_1x": one["peak_mib"],
                        "peak_mib_10x": ten["peak_mib"],
                        "peak_ratio": ten["peak_mib"] / one["peak_mib"],
                        "objects_10x": ten["summary"]["objects"],
                    },
                )
            )
        if "dask" not in skip:
            recs = []
            for k in range(recordings):
                p = work / f"dask_rec{k}.aedat4"
                if not p.exists():
                    shutil.copy(demo.path("conveyor"), p)
                recs.append(p)
            d = dask_speedup(recs, "conveyor", model_of("conveyor"))
            rows.append(BenchRow("dask-2-vs-1", "evsort", 0, d["two_workers_s"], extra=d))
        emit(rows, as_json, "whole sorting pipeline (one core per process)")
