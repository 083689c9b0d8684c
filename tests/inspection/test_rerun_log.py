"""Rerun logging: thinning, a logged run saved to .rrd, and `evsort view --rerun --save`."""

from __future__ import annotations

import numpy as np
import pytest

rr = pytest.importorskip("rerun")

from evsort.inspection.rerun_log import RerunLogger, decimate, log_run  # noqa: E402


@pytest.fixture
def rerun_on(monkeypatch):
    """tests/conftest.py switches rerun off (RERUN=off); these tests write .rrd files."""
    monkeypatch.delenv("RERUN", raising=False)


def test_decimate_keeps_at_most_the_budget():
    assert decimate(10, 20) == slice(None)
    idx = np.arange(1000)[decimate(1000, 300)]
    assert len(idx) <= 300 and len(idx) >= 250 and idx[0] == 0
    assert len(np.arange(5)[decimate(5, 0)]) == 0


def test_needs_somewhere_to_log(rerun_on, monkeypatch, tmp_path):
    from evsort.inspection.errors import ConfigError

    with pytest.raises(ConfigError, match="save"):
        RerunLogger("x", 4, 4)
    monkeypatch.setenv("RERUN", "off")
    with pytest.raises(ConfigError, match="RERUN=off"):
        RerunLogger("x", 4, 4, save=tmp_path / "x.rrd")


def test_a_run_with_objects_saved_to_rrd(tmp_path, rerun_on):
    from evsort.datasets.synthetic import simulate
    from evsort.inspection.pipeline import Pipeline
    from evsort.inspection.runner import Runner

    rec = simulate("freefall", objects=1, seed=3, frames=True)
    out = tmp_path / "run.rrd"
    logger = RerunLogger("sim", rec.width, rec.height, save=out, max_points_per_s=100_000, batch_us=10_000)
    runner = Runner(Pipeline.load("freefall"))
    log_run(runner, rec.chunks(), logger)
    assert out.exists() and out.stat().st_size > 10_000
    assert logger.logged_objects == runner.stats.samples >= 1
    dur_s = (runner.stats.t_end_us - runner.stats.t_first_us) / 1e6
    # thinned: never more than the budget per batch (plus one batch of rounding)
    assert 0 < logger.logged_points <= 100_000 * (dur_s + 0.02)


def test_view_cli_saves_rrd(tmp_path, real, rerun_on):
    from evsort.app.cli.main import main

    out = tmp_path / "view.rrd"
    rc = main(["view", str(real("aedat2/davis240c_IMU_translBoxes.aedat")), "--rerun", "--save", str(out),
               "--set", "stc.dt_us=1000"])
    assert rc == 0 and out.stat().st_size > 0
    assert main(["view", str(real("aedat2/davis240c_IMU_translBoxes.aedat"))]) == 2  # --rerun is required


def test_objects_share_a_fixed_set_of_entity_slots(tmp_path, rerun_on):
    """Four objects into two slots: the .rrd holds two object paths, never one per object."""
    import re
    import subprocess

    from evsort.datasets.synthetic import simulate
    from evsort.inspection.pipeline import Pipeline
    from evsort.inspection.rerun_log import rerun_binary
    from evsort.inspection.runner import Runner

    binary = rerun_binary()
    if binary is None:
        pytest.skip("the rerun program is not installed beside rerun-sdk")
    rec = simulate("freefall", objects=4, seed=3, frames=False)
    out = tmp_path / "slots.rrd"
    logger = RerunLogger("sim", rec.width, rec.height, save=out, object_slots=2)
    log_run(Runner(Pipeline.load("freefall")), rec.chunks(), logger)
    assert logger.logged_objects == 4
    listing = subprocess.run([binary, "rrd", "print", str(out)], capture_output=True, text=True, check=True).stdout
    paths = set(re.findall(r" - (/(?:camera/objects|camera/tracks|objects)/[^ ]+) - ", listing))
    assert paths == {f"/{kind}/{k}" for kind in ("camera/objects", "camera/tracks", "objects") for k in (0, 1)}


def test_a_slot_is_reused_only_after_its_object_ended(tmp_path, rerun_on):
    from evsort.inspection.errors import ConfigError

    logger = RerunLogger("x", 4, 4, save=tmp_path / "x.rrd", object_slots=2)
    assert logger._slot_for(0, 100) == 0
    assert logger._slot_for(50, 150) == 1  # 0 is still busy
    assert logger._slot_for(120, 200) == 0  # 0 ended at 100
    assert logger._slot_for(130, 300) == 1  # 1 ended at 150
    # more objects at once than slots: the one that ended longest ago gives way
    assert logger._slot_for(140, 400) == 0
    with pytest.raises(ConfigError, match="object_slots"):
        RerunLogger("x", 4, 4, save=tmp_path / "y.rrd", object_slots=0)


def test_without_rerun_sdk_logging_is_one_clear_error(monkeypatch, tmp_path, rerun_on):
    import sys

    from evsort.inspection.errors import ConfigError

    monkeypatch.setitem(sys.modules, "rerun", None)
    with pytest.raises(ConfigError, match=r"needs rerun-sdk.*\[viz\]"):
        RerunLogger("x", 4, 4, save=tmp_path / "x.rrd")


def test_rerun_is_imported_with_its_allocator_purging_at_once():
    # rerun-sdk's mimalloc kept freed pages for 1 s, which made `evsort view` grow with the batches logged;
    # mimalloc prints its options when MIMALLOC_VERBOSE is set, in a fresh interpreter that loads the SDK
    import os
    import subprocess
    import sys

    code = ("import os; from evsort.inspection.rerun_log import import_rerun; import_rerun(); "
            "print('left in environment:', 'MIMALLOC_PURGE_DELAY' in os.environ)")
    env = {k: v for k, v in os.environ.items() if not k.startswith("MIMALLOC_")}
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                         env={**env, "MIMALLOC_VERBOSE": "1"})
    assert res.returncode == 0, res.stderr[-2000:]
    assert "left in environment: False" in res.stdout
    delays = [line for line in res.stderr.splitlines() if "'purge_delay'" in line]
    assert delays and all(line.split(":")[-1].strip() == "0" for line in delays), delays
