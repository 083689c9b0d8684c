"""Batch classification: one pipeline over many recordings, on local processes or a Dask cluster.

Each recording is one task (:func:`classify_recording`): it builds the pipeline
from its dict form, streams the file in bounded memory and returns the result
rows of its objects (:mod:`~evsort.inspection.results`) with its figures. Tasks
share nothing, so the same function runs in a :class:`~concurrent.futures.ProcessPoolExecutor`
(``engine="local"``) or as a Dask task (``engine="dask"``: the cluster at
``scheduler``, else a :class:`distributed.LocalCluster`).

:class:`BatchJob` commits every finished recording atomically: its rows go to a
part file (written aside, then renamed) under ``OUT.parts/`` and, in one
transaction, to the SQLite database. An interrupted job started again with
``resume=True`` skips the recordings whose part exists, so no row is lost or
written twice; the CSV is assembled from the parts, in input order, at the end.
A recording that cannot be read is reported (``failed``), the others complete.

Pointing ``--engine dask`` at a real cluster: start ``dask scheduler`` on one
machine and ``dask worker tcp://SCHEDULER:8786 --nthreads 1`` on each worker
(one thread per worker process: the stages are single-threaded numba kernels),
with evsort installed and the recordings at the same paths everywhere (a
shared file system), then run ``evsort classify ... --engine dask --scheduler
tcp://SCHEDULER:8786``.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
import uuid
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path

from .errors import ConfigError, EvsortError
from .results import ALL_COLUMNS, decision_row
from .sinks import CsvSink, RunInfo, SinkSet, SqliteSink

__all__ = ["BatchJob", "RecordingResult", "classify_recording", "config_hash", "expand_inputs", "local_cluster"]

#: Seconds between progress reports from inside a recording ...
PROGRESS_EVERY_S = 0.25
#: ... or, whichever comes first, the fraction of it read since the last report (a short recording read in
#: less than PROGRESS_EVERY_S still moves a bar through it instead of jumping from 0 to done).
PROGRESS_STEP = 0.05


# A LocalCluster's scheduler and nannies share this process, and so the job's cores: their default 20 ms
# event-loop tick, 100 ms memory monitor, 500 ms system monitor and the workers' 10 ms stack sampler cost the
# client process ~6-8 % of a core while idle and 0.12-0.25 CPU s per 4-task job (2-core AMD EPYC); with these,
# ~1.2 % and 0.07-0.09 s. None of them changes what a task computes.
LOCAL_CLUSTER_CONFIG = {
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.worker.profile.enabled": False,
}


@dataclass
class RecordingResult:
    """What one recording's task returns."""

    recording: str
    rows: list[dict] = field(default_factory=list)
    error: str | None = None
    events: int = 0
    duration_us: int = 0
    wall_s: float = 0.0
    #: CPU seconds of the process that ran it, over the task (pipeline build and set-up included)
    cpu_s: float = 0.0
    started: float = 0.0
    ended: float = 0.0

    @property
    def ok(self) -> bool:
        return self.error is None


def config_hash(spec: dict) -> str:
    """A short hash of a pipeline's dict form (what the ``runs`` table records)."""
    return hashlib.sha256(json.dumps(spec, sort_keys=True, default=str).encode()).hexdigest()[:16]


def expand_inputs(inputs: Iterable[str | os.PathLike]) -> list[Path]:
    """Files as given, directories as the recordings in them (sorted, by the readers' extensions)."""
    from .io import READERS

    exts = sorted({e for c in READERS.values() for e in c.extensions}, key=len, reverse=True)
    out: list[Path] = []
    for item in inputs:
        p = Path(item)
        if p.is_dir():
            found = sorted(
                f
                for f in p.rglob("*")
                if f.is_file() and any(f.name.lower().endswith(e) for e in exts) and not f.name.endswith(".truth.json")
            )
            if not found:
                raise ConfigError(f"{p}: no recordings in this folder (looked for {', '.join(exts)})")
            out += found
        else:
            out.append(p)  # a missing file fails as its own task, reported with the others
    return out


def classify_recording(
    path: str, spec: dict, base_dir: str | None = None, progress: Callable[[str, float], None] | None = None
) -> RecordingResult:
    """Run the pipeline ``spec`` over one recording; never raises for a bad recording (``error`` says why)."""
    from .io import open_recording
    from .pipeline import Pipeline
    from .runner import Runner

    res = RecordingResult(str(path), started=time.time())
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        pipe = Pipeline.from_spec(spec, base_dir=base_dir)
        runner = Runner(pipe)
        with open_recording(path) as reader:
            dur = reader.info.duration_us
            t_origin = None
            last, last_fraction = 0.0, 0.0
            at: dict[int, int] = {}  # object id -> its row
            for r in runner.run(reader):
                raw = r.raw
                if raw is not None:
                    res.events += raw.events.t.shape[0]
                    if t_origin is None:
                        t_origin = raw.t_start
                    if progress is not None and dur:
                        now = time.perf_counter()
                        fraction = min(1.0, (raw.t_end - t_origin) / dur)
                        if now - last >= PROGRESS_EVERY_S or fraction - last_fraction >= PROGRESS_STEP:
                            last, last_fraction = now, fraction
                            progress(str(path), fraction)
                for d in r.decisions:
                    at[d.object_id] = len(res.rows)
                    res.rows.append(decision_row(d, str(path)))
                for d in r.revisions:  # a refined firing time replaces the object's row
                    i = at.get(d.object_id)
                    if i is not None:
                        res.rows[i] = decision_row(d, str(path))
        st = runner.stats
        if st.t_first_us is not None and st.t_end_us is not None:
            res.duration_us = int(st.t_end_us - st.t_first_us)
    except EvsortError as e:
        res.error = str(e)
    except (OSError, ValueError, MemoryError) as e:
        res.error = f"{type(e).__name__}: {e}"
    res.wall_s = time.perf_counter() - t0
    res.cpu_s = time.process_time() - c0
    res.ended = time.time()
    if progress is not None and res.ok:
        progress(str(path), 1.0)
    return res


def _part_name(index: int, path: Path) -> str:
    safe = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in path.name)
    return f"{index:06d}-{safe}.json"


class BatchJob:
    """Many recordings through one pipeline, committed one recording at a time.

    Parameters
    ----------
    inputs : list of Path
        Recordings, in the order the CSV lists them.
    spec : dict
        The pipeline's dict form (:meth:`Pipeline.to_spec`), overrides and model applied.
    out : Path
        The CSV written at the end (its parts live in ``OUT.parts/`` meanwhile).
    db : Path, optional
        SQLite database (``runs``, ``objects``, ``failed`` tables), written as recordings finish.
    jobs : int
        Worker processes (local) or the size of the LocalCluster (dask).
    engine : {"local", "dask"}
    scheduler : str, optional
        Address of a running Dask scheduler (else a LocalCluster is started).
    resume : bool
        Continue an interrupted job: recordings already committed are skipped.
    model : str
        Recorded in the ``runs`` table.
    base_dir : str, optional
        Where relative paths in the pipeline's parameters are relative to.
    sinks : list of ResultSink, optional
        More sinks fed each recording's rows as it is committed (the pipeline's
        sink stages, taken out of it); closed at the end.
    """

    def __init__(
        self,
        inputs: list[Path],
        spec: dict,
        out: Path,
        *,
        db: Path | None = None,
        jobs: int = 1,
        engine: str = "local",
        scheduler: str | None = None,
        resume: bool = False,
        model: str = "",
        base_dir: str | None = None,
        on_error: Callable[[str, str], None] | None = None,
        sinks: list | None = None,
    ):
        if engine not in ("local", "dask"):
            raise ConfigError(f"--engine {engine!r}: choose local or dask")
        if jobs < 1:
            raise ConfigError(f"--jobs {jobs}: must be at least 1")
        self.inputs = [Path(p) for p in inputs]
        self.spec = spec
        self.out = Path(out)
        self.db = Path(db) if db is not None else None
        self.jobs = jobs
        self.engine = engine
        self.scheduler = scheduler
        self.resume = resume
        self.model = model
        self.base_dir = base_dir
        self.hash = config_hash(spec)
        self.parts = self.out.with_name(self.out.name + ".parts")
        self.results: dict[int, RecordingResult] = {}
        self.skipped: list[int] = []
        self._on_error = on_error
        self._extra_sinks = list(sinks or [])
        #: sinks that failed during :meth:`run`, by name: why
        self.sink_errors: dict[str, str] = {}

    # bookkeeping -----------------------------------------------------------------
    def _manifest(self) -> dict:
        return {"config_hash": self.hash, "inputs": [str(p) for p in self.inputs]}

    def _prepare(self) -> list[int]:
        """Indices still to run; sets up the parts folder (fresh, or checked for a resume)."""
        man_path = self.parts / "manifest.json"
        if self.resume and man_path.exists():
            man = json.loads(man_path.read_text())
            if man.get("config_hash") != self.hash:
                raise ConfigError(
                    f"--resume: {self.parts} was written with another pipeline configuration "
                    f"({man.get('config_hash')} vs {self.hash}); run without --resume to start again"
                )
            if man.get("inputs") != [str(p) for p in self.inputs]:
                raise ConfigError(
                    f"--resume: {self.parts} was written for other recordings; give the same inputs "
                    "or run without --resume"
                )
            self.job_id = man["job"]
        else:
            if self.parts.exists():
                for f in self.parts.iterdir():
                    f.unlink()
            self.parts.mkdir(parents=True, exist_ok=True)
            self.job_id = uuid.uuid4().hex[:12]
            man = self._manifest() | {"job": self.job_id}
            tmp = man_path.with_suffix(".tmp")
            tmp.write_text(json.dumps(man))
            os.replace(tmp, man_path)
        todo = []
        for i, p in enumerate(self.inputs):
            part = self.parts / _part_name(i, p)
            if part.exists():
                self.results[i] = RecordingResult(**json.loads(part.read_text()))
                self.skipped.append(i)
            else:
                todo.append(i)
        return todo

    def run_id(self, index: int) -> str:
        return f"{self.job_id}-{index:06d}"

    def _commit(self, index: int, res: RecordingResult, sinks: SinkSet) -> None:
        """One recording, atomically: the database transaction, then the part file that marks it done."""
        run = RunInfo(self.run_id(index), res.recording, self.hash, self.model, res.started, res.ended, job=self.job_id)
        if res.ok:
            sinks.write(run, res.rows)
            part = self.parts / _part_name(index, self.inputs[index])
            tmp = part.with_suffix(".tmp")
            tmp.write_text(json.dumps(asdict(res)))
            os.replace(tmp, part)  # the recording counts as done only once this name exists
        else:
            sinks.write_failed(run, res.error or "")
        self.results[index] = res

    # running ---------------------------------------------------------------------
    def run(
        self,
        on_result: Callable[[int, RecordingResult], None] | None = None,
        progress: Callable[[str, float], None] | None = None,
    ) -> list[RecordingResult]:
        """Run what is left, commit each recording as it finishes, write the CSV; results in input order."""
        todo = self._prepare()
        own = [SqliteSink(self.db)] if self.db is not None else []
        sinks = SinkSet(own + self._extra_sinks, on_error=self._on_error)
        try:
            if todo:
                runner = self._run_dask if self.engine == "dask" else self._run_local
                for i, res in runner(todo, progress):
                    self._commit(i, res, sinks)
                    if on_result is not None:
                        on_result(i, res)
        finally:
            sinks.close()
            self.sink_errors = dict(sinks.errors)
        self._write_csv()
        return [self.results[i] for i in range(len(self.inputs)) if i in self.results]

    @property
    def failed(self) -> list[RecordingResult]:
        return [r for r in self.results.values() if not r.ok]

    def _write_csv(self) -> None:
        tmp = self.out.with_name(self.out.name + ".tmp")
        sink = CsvSink(tmp)
        for i in range(len(self.inputs)):
            r = self.results.get(i)
            if r is not None and r.ok:
                sink.write(None, r.rows)
        sink.close()
        os.replace(tmp, self.out)
        if not self.failed:  # every recording is in the CSV: the parts have served
            for f in self.parts.iterdir():
                f.unlink()
            self.parts.rmdir()

    def _run_local(self, todo: list[int], progress):
        args = [(str(self.inputs[i]), self.spec, self.base_dir) for i in todo]
        if self.jobs == 1:
            for i, a in zip(todo, args):
                yield i, classify_recording(*a, progress=progress)
            return
        import multiprocessing as mp
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

        ctx = mp.get_context("spawn")  # no forked numba or thread state; starts like a cluster worker
        with ctx.Manager() as manager:
            queue = manager.Queue() if progress is not None else None
            with ProcessPoolExecutor(self.jobs, mp_context=ctx) as pool:
                futures = {pool.submit(_classify_reporting, *a, queue): i for i, a in zip(todo, args)}
                pending = set(futures)
                while pending:
                    done, pending = wait(pending, timeout=0.1, return_when=FIRST_COMPLETED)
                    _drain(queue, progress)
                    for f in sorted(done, key=futures.get):
                        yield futures[f], f.result()
                _drain(queue, progress)

    def _run_dask(self, todo: list[int], progress):
        try:
            from dask.distributed import Client, as_completed
        except ImportError:
            raise ConfigError("--engine dask needs dask.distributed: pip install 'evsort[dist]'") from None
        cluster = None
        if self.scheduler:
            client = Client(self.scheduler)
        else:
            cluster = local_cluster(self.jobs)
            client = Client(cluster)
        try:
            futures = {
                client.submit(
                    classify_recording,
                    str(self.inputs[i]),
                    self.spec,
                    self.base_dir,
                    key=f"evsort-{self.job_id}-{i}",
                    pure=False,
                ): i
                for i in todo
            }
            for fut in as_completed(list(futures)):
                i = futures[fut]
                yield i, fut.result()
                if progress is not None:
                    progress(str(self.inputs[i]), 1.0)
        finally:
            client.close()
            if cluster is not None:
                cluster.close()


def local_cluster(workers: int):
    """A :class:`distributed.LocalCluster` of ``workers`` one-thread worker processes, no dashboard, with
    :data:`LOCAL_CLUSTER_CONFIG` (its workers inherit it)."""
    import dask
    from dask.distributed import LocalCluster

    with dask.config.set(LOCAL_CLUSTER_CONFIG):
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)


def _classify_reporting(path, spec, base_dir, queue):
    report = (lambda p, f: queue.put((p, f))) if queue is not None else None
    return classify_recording(path, spec, base_dir, report)


def _drain(queue, progress) -> None:
    if queue is None or progress is None:
        return
    while True:
        try:
            p, f = queue.get_nowait()
        except Exception:  # noqa: BLE001 - queue.Empty from a manager proxy
            return
        progress(p, f)


def summarize(results: list[RecordingResult]) -> dict:
    """Objects per class and decision, events/s, real-time factor, latency percentiles, failures."""
    import numpy as np

    rows = [r for res in results if res.ok for r in res.rows]
    by = {}
    for r in rows:
        key = (str(r.get("label")), str(r.get("decision")))
        by[key] = by.get(key, 0) + 1
    wall = sum(res.wall_s for res in results if res.ok)
    events = sum(res.events for res in results if res.ok)
    dur = sum(res.duration_us for res in results if res.ok)

    def pct(col, q):
        v = np.array([r[col] for r in rows if r.get(col) is not None], float)
        return float(np.percentile(v, q)) if v.size else None

    return {
        "recordings": len(results),
        "failed": [{"recording": r.recording, "error": r.error} for r in results if not r.ok],
        "objects": len(rows),
        "by_class_decision": {f"{k[0]}/{k[1]}": v for k, v in sorted(by.items())},
        "events": events,
        "events_per_s": events / wall if wall else None,
        "real_time_factor": dur / 1e6 / wall if wall else None,
        "wall_s": wall,
        "stream_latency_us": {"p50": pct("stream_latency_us", 50), "p99": pct("stream_latency_us", 99)},
        "processing_latency_us": {"p50": pct("processing_latency_us", 50), "p99": pct("processing_latency_us", 99)},
        "columns": list(ALL_COLUMNS),
    }


def prepare_pipeline(config: str | os.PathLike, overrides: Iterable[str] = (), model: str | os.PathLike | None = None):
    """The pipeline a sorting command runs: a preset or file, its model, its overrides, its sorters on.

    ``model`` goes to the pipeline's classifier stage (its ``model`` parameter);
    a pipeline without one gets the stage the model file names (its method),
    in front of the sorters. Sorter stages that a preset ships switched off (so
    that ``evsort track`` runs without a model) are switched on once a
    classifier is there, unless an override says otherwise.
    """
    from .pipeline import Pipeline
    from .stages import StageKind

    overrides = list(overrides)
    pipe = Pipeline.load(config)
    if model is not None:
        model = str(model)
        if not Path(model).exists():
            raise ConfigError(f"--model {model}: no such file")
        clf = [s for s in pipe.steps if s.kind is StageKind.CLASSIFIER]
        if clf:
            pipe.set(clf[0].id, "model", model)
            pipe.enable(clf[0].id)
        else:
            try:
                from .models import read_model_file
            except ImportError:  # pragma: no cover - the models module ships with the classifiers
                raise ConfigError("--model needs the classifier stages (evsort.inspection.models)") from None
            method = read_model_file(model, tensors=False).method
            at = next((i for i, s in enumerate(pipe.steps) if s.kind is StageKind.SORTER), len(pipe.steps))
            pipe.insert(at, method, {"model": model})
    pipe.apply_overrides(overrides)
    if any(s.kind is StageKind.CLASSIFIER for s in pipe.enabled_steps()):
        for s in pipe.steps:
            told = any(o.replace(" ", "").startswith(f"{s.id}.enabled=") for o in overrides)
            if s.kind is StageKind.SORTER and not s.enabled and not told:
                pipe.enable(s.id)
    pipe.validate()
    return pipe
