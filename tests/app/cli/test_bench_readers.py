"""``evsort bench readers``: rows in the shared bench output, evsort next to the peers, same event counts."""

from __future__ import annotations

import json

import pytest

from evsort.app.bench.readers_cli import bench_files
from evsort.inspection.synthetic_recording import (
    producible_formats,
    write_synthetic_any,
)


@pytest.mark.parametrize("fmt", [f for f in ("evt2", "evt3") if f in producible_formats()])
def test_evsort_and_peers_read_the_same_events(fmt, tmp_path):
    path = write_synthetic_any(tmp_path / f"s.{fmt}.raw", 30_000, fmt, width=640, height=480)
    rows = [
        r for r in bench_files([(fmt, path, "synthetic")], repeat=1) if r.extra.get("file") in ("synthetic", path.name)
    ]
    impls = {r.implementation for r in rows}
    assert "evsort" in impls and impls & {"faery", "expelliarmus"}
    assert {r.events for r in rows} == {30_000}
    assert all(r.task == f"read {fmt}" and r.seconds > 0 for r in rows)


def test_json_rows_of_the_command(tmp_path, cli):
    fmts = producible_formats()
    assert fmts, "no writable format registered"
    fmt, ext = sorted(fmts.items())[0]
    path = write_synthetic_any(tmp_path / f"s{ext}", 20_000, fmt)
    res = cli("bench", "readers", "--files", path, "--repeat", "1", "--json")
    assert res.returncode == 0, res.stderr
    rows = json.loads(res.stdout)
    assert rows and all(
        {"task", "implementation", "events", "seconds", "mev_per_s", "ns_per_event"} <= r.keys() for r in rows
    )
    assert any(r["implementation"] == "evsort" and r["events"] == 20_000 for r in rows)


def test_bad_arguments_are_one_error_line(cli):
    res = cli("bench", "readers", "--events", "0")
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert res.stderr.strip() == "evsort: error: --events, --memory-events and --repeat must be positive"
