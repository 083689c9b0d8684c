"""The example third-party plugin (packaging/examples/evsort-size-gate) installs, lists, runs and shows in the GUI.

It is pip-installed into a scratch folder (``--target``) and reached through
``PYTHONPATH`` in child processes only, so nothing stays installed in the test's
environment; the folder is removed at the end. The listing cache
(``inspection/stage_listing.py``) is filled without the plugin first, so the test
also proves that the cache notices a newly installed plugin.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from evsort.datasets import demo
from evsort.inspection.user_dirs import user_cache_dir

REPO = Path(__file__).resolve().parents[2]
PLUGIN = REPO / "packaging" / "examples" / "evsort-size-gate"
EVSORT = [sys.executable, "-m", "evsort.app"]

# One child process: the gate in a pipeline over the conveyor demo, then the GUI's pipeline panel.
CHILD = r"""
import json, sys
from evsort.inspection.io import open_recording
from evsort.inspection.pipeline import Pipeline
from evsort.inspection.runner import Runner

pipe = Pipeline.load(sys.argv[2])
rows = []
for res in Runner(pipe).run(open_recording(sys.argv[1])):
    for d in res.decisions:
        rows.append({"id": d.object_id, "label": d.label, "extent_mm": d.extra.get("extent"), "action": d.action,
                     "t_start_us": d.object.t_start_us})

from evsort.app.gui.application import qt_application
from evsort.app.gui.pipeline_panel import PipelinePanel

app = qt_application(True)
panel_pipe = Pipeline.load("conveyor")
panel = None
def apply(change, tag):
    change(panel.pipeline)
    panel.refresh()
panel = PipelinePanel(panel_pipe, apply)
offered = [panel.add_box.itemText(i) for i in range(panel.add_box.count())]
panel.add_stage("size_gate")
listed = [panel.list.item(i).text() for i in range(panel.list.count())]
print(json.dumps({"rows": rows, "offered": offered, "listed": listed}))
"""


def _run(cmd, env, cwd):
    res = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=600, env=env, cwd=cwd)
    assert res.returncode == 0, f"{' '.join(map(str, cmd))} failed:\n{res.stdout[-3000:]}\n{res.stderr[-3000:]}"
    return res.stdout


@pytest.fixture
def plugin_env(tmp_path):
    """Child environment with the plugin installed in a scratch folder (removed afterwards)."""
    src = tmp_path / "src"
    shutil.copytree(PLUGIN, src, ignore=shutil.ignore_patterns("build", "*.egg-info"))  # builds leave files there
    target = tmp_path / "site"
    _run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--no-index",
          "--target", target, src], os.environ.copy(), tmp_path)
    assert (target / "evsort_size_gate" / "stage.py").exists()
    env = os.environ.copy()
    env["NUMBA_CACHE_DIR"] = os.environ.get("NUMBA_CACHE_DIR") or str(user_cache_dir() / "numba")  # warm kernels
    env["EVSORT_CACHE_DIR"] = str(tmp_path / "cache")  # a listing cache of its own
    env["QT_QPA_PLATFORM"] = "offscreen"
    env.pop("PYTHONPATH", None)
    yield env, target
    shutil.rmtree(target)
    assert not target.exists()


def test_the_size_gate_plugin_lists_runs_and_shows_in_the_gui(plugin_env, tmp_path):
    env, target = plugin_env
    before = _run([*EVSORT, "plugins", "list", "--json"], env, tmp_path)  # fills the listing cache
    assert "size_gate" not in {s["name"] for s in json.loads(before)}
    with_plugin = {**env, "PYTHONPATH": str(target)}
    listed = {s["name"]: s for s in json.loads(_run([*EVSORT, "plugins", "list", "--json"], with_plugin, tmp_path))}
    assert "size_gate" in listed, "the cached listing did not notice the newly installed plugin"
    assert not listed["size_gate"]["broken"]
    text = _run([*EVSORT, "plugins", "list", "--kind", "classifier"], with_plugin, tmp_path)
    assert "size_gate" in text and "evsort-size-gate 0.1.0" in text

    out = json.loads(_run([sys.executable, "-c", CHILD, demo.path("conveyor"), PLUGIN / "size_gate.toml"],
                          with_plugin, tmp_path).splitlines()[-1])
    rows = sorted(out["rows"], key=lambda r: r["t_start_us"])
    truth = sorted(json.loads(demo.truth_path("conveyor").read_text())["objects"], key=lambda o: o["t_in_view_us"][0])
    assert len(rows) == len(truth) == 6
    px_per_mm = 4.0  # the scene's scale (truth: px_per_m 4000), as in size_gate.toml
    for row, obj in zip(rows, truth):
        true_mm = obj["appearance"]["length_px"] / px_per_mm
        # the measured length (90 % of the events along the bean's major axis) is within 8 % of the drawn length
        assert row["extent_mm"] == pytest.approx(true_mm, rel=0.08), (row, true_mm)
        expected = "small" if row["extent_mm"] < 13.5 else "large" if row["extent_mm"] > 15.0 else "ok"
        assert row["label"] == expected
        assert row["action"] == ("pass" if expected == "ok" else "eject")
    assert {r["label"] for r in rows} == {"small", "ok", "large"}  # the demo's beans fall on both sides of the range

    assert "size_gate" in out["offered"]
    assert any(item.startswith("size_gate") and "classifier" in item for item in out["listed"])
