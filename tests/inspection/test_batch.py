"""Batch classification: local pool and Dask give the same rows, failures are reported, --resume after a kill."""

import json
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import time

import pytest

from evsort.datasets import demo
from evsort.inspection.batch import (
    BatchJob,
    classify_recording,
    expand_inputs,
    summarize,
)
from evsort.inspection.pipeline import Pipeline
from evsort.inspection.results import RESULT_COLUMNS, compare_key
from evsort.inspection.sinks import read_csv_rows


def _spec(scene="conveyor"):
    pipe = Pipeline.load(scene)
    pipe.insert(pipe.index("eject"), "truth_label")  # finds NAME.truth.json beside each recording
    pipe.enable("eject")
    return pipe.to_spec()


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """Three copies of the conveyor demo (truth beside each) and one unreadable file."""
    d = tmp_path_factory.mktemp("recs")
    out = []
    for k in range(3):
        p = d / f"belt{k}.aedat4"
        shutil.copy(demo.path("conveyor"), p)
        shutil.copy(demo.truth_path("conveyor"), d / f"belt{k}.truth.json")
        out.append(p)
    bad = d / "broken.aedat4"
    bad.write_bytes(b"#!AER-DAT4.0\r\n" + b"\x00" * 64)
    return out, bad


@pytest.fixture(scope="module")
def reference(recordings):
    good, _ = recordings
    return [compare_key(r) for p in good for r in classify_recording(str(p), _spec()).rows]


def test_one_recording_gives_rows_in_the_fixed_schema(recordings):
    good, _ = recordings
    res = classify_recording(str(good[0]), _spec())
    assert res.ok and len(res.rows) == 6 and res.events > 0 and res.duration_us > 400_000
    assert tuple(res.rows[0])[: len(RESULT_COLUMNS)] == RESULT_COLUMNS
    assert {r["decision"] for r in res.rows} == {"eject", "pass"}


def test_local_pool_reports_the_failed_recording_and_completes_the_others(recordings, reference, tmp_path):
    good, bad = recordings
    out, db = tmp_path / "r.csv", tmp_path / "r.sqlite"
    job = BatchJob([good[0], bad, good[1], good[2]], _spec(), out, db=db, jobs=2, model="none")
    results = job.run()
    assert [r.ok for r in results] == [True, False, True, True]
    assert "broken.aedat4" in results[1].error
    assert [compare_key(r) for r in read_csv_rows(out)] == reference
    con = sqlite3.connect(db)
    assert con.execute("SELECT count(*) FROM objects").fetchone() == (18,)
    assert con.execute("SELECT recording FROM failed").fetchall() == [(str(bad),)]
    assert con.execute("SELECT count(DISTINCT config_hash), count(*) FROM runs").fetchone() == (1, 4)
    s = summarize(results)
    assert s["objects"] == 18 and s["failed"][0]["recording"] == str(bad)
    assert s["by_class_decision"] == {"borlotti/eject": 9, "white/pass": 9}
    assert job.parts.exists()  # kept while a recording failed, so --resume retries only that one


def test_dask_local_cluster_gives_the_local_rows(recordings, reference, tmp_path):
    pytest.importorskip("dask.distributed")
    good, _ = recordings
    out = tmp_path / "r.csv"
    results = BatchJob(good, _spec(), out, jobs=2, engine="dask").run()
    assert all(r.ok for r in results)
    assert [compare_key(r) for r in read_csv_rows(out)] == reference
    assert not (tmp_path / "r.csv.parts").exists()


def test_local_cluster_workers_run_without_the_stack_sampler_and_fast_ticks():
    pytest.importorskip("dask.distributed")
    import dask
    from dask.distributed import Client

    from evsort.inspection.batch import LOCAL_CLUSTER_CONFIG, local_cluster

    keys = sorted(LOCAL_CLUSTER_CONFIG)
    with local_cluster(1) as cluster, Client(cluster) as client:
        seen = client.submit(lambda: [dask.config.get(k) for k in keys], pure=False).result()
    assert seen == [LOCAL_CLUSTER_CONFIG[k] for k in keys]
    assert dask.config.get("distributed.worker.profile.enabled") is True  # this process's config is left alone


_KILLABLE = """
import sys, time
from pathlib import Path
from evsort.inspection.batch import BatchJob
import json
spec = json.loads(Path(sys.argv[1]).read_text())
paths = [Path(p) for p in sys.argv[3:]]
def slow(i, res):
    time.sleep(60)  # the test kills the job here, after the first recording was committed
BatchJob(paths, spec, Path(sys.argv[2]), db=Path(sys.argv[2]).with_suffix(".sqlite")).run(on_result=slow)
"""


def test_resume_after_a_kill_loses_and_duplicates_nothing(recordings, reference, tmp_path):
    good, _ = recordings
    spec_file = tmp_path / "spec.json"
    spec_file.write_text(json.dumps(_spec()))
    out = tmp_path / "r.csv"
    env = dict(os.environ, NUMBA_NUM_THREADS="1")
    proc = subprocess.Popen([sys.executable, "-c", _KILLABLE, str(spec_file), str(out), *map(str, good)], env=env)
    parts = tmp_path / "r.csv.parts"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and proc.poll() is None:
        if parts.exists() and any(p.name != "manifest.json" and p.suffix == ".json" for p in parts.iterdir()):
            break
        time.sleep(0.1)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not out.exists()
    job = BatchJob(good, _spec(), out, db=out.with_suffix(".sqlite"), resume=True)
    job.run()
    assert job.skipped == [0]
    assert [compare_key(r) for r in read_csv_rows(out)] == reference
    con = sqlite3.connect(out.with_suffix(".sqlite"))
    assert con.execute("SELECT count(*), count(DISTINCT run_id) FROM objects").fetchone() == (18, 3)


def test_resume_refuses_another_configuration(recordings, tmp_path):
    from evsort.inspection.errors import ConfigError

    good, bad = recordings
    out = tmp_path / "r.csv"
    BatchJob([good[0], bad], _spec(), out).run()
    spec = _spec()
    spec["stage"][1]["params"]["dt_us"] = 800
    with pytest.raises(ConfigError, match="another pipeline configuration"):
        BatchJob([good[0], bad], spec, out, resume=True).run()


def test_folders_expand_to_their_recordings(recordings):
    good, bad = recordings
    found = expand_inputs([good[0].parent])
    assert found == sorted([*good, bad])
    assert all(not p.name.endswith(".json") for p in found)


def test_progress_moves_through_a_recording_read_faster_than_the_report_interval(recordings, monkeypatch):
    from evsort.inspection import batch

    monkeypatch.setattr(batch, "PROGRESS_EVERY_S", 3600.0)  # only the fraction step can trigger a report
    good, _ = recordings
    seen = []
    res = classify_recording(str(good[0]), _spec(), progress=lambda _p, f: seen.append(f))
    assert res.ok and seen[-1] == 1.0
    inside = [f for f in seen if 0 < f < 1]
    assert len(inside) >= int(0.8 / batch.PROGRESS_STEP)  # every PROGRESS_STEP of the recording, not 0 then 1
    assert all(b - a >= batch.PROGRESS_STEP for a, b in zip(inside, inside[1:])) and inside == sorted(inside)
