"""The desktop bundle builds, and its GUI (offscreen), demo, stage listing and plugin folder work.

Builds with ``bash packaging/build_bundle.sh`` into a scratch folder (PyInstaller, then the
kernel warm-up that fills the shipped numba seed), then runs the bundled executable only — no
Python of the test environment is involved — with a fresh user cache, as a new user would.
Slow (minutes of CPU: PyInstaller's analysis and the first compilation of the kernels).
``EVSORT_TEST_BUNDLE=dist/evsort`` runs the same checks on a bundle built before.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
PLUGIN = REPO / "packaging" / "examples" / "evsort-size-gate"

pytestmark = [
    pytest.mark.slow,
    pytest.mark.timeout(5400),
    pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the build script makes the Linux bundle"),
]


def _run(cmd, env=None, cwd=None, timeout=1800):
    res = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=timeout, env=env, cwd=cwd)
    assert res.returncode == 0, f"{' '.join(map(str, cmd))} failed ({res.returncode}):\n{res.stdout[-4000:]}\n" \
                                f"{res.stderr[-4000:]}"
    return res.stdout


@pytest.fixture(scope="module")
def bundle(tmp_path_factory) -> Path:
    """The bundle built here; ``EVSORT_TEST_BUNDLE=dist/evsort`` tests one built before instead."""
    if os.environ.get("EVSORT_TEST_BUNDLE"):
        return Path(os.environ["EVSORT_TEST_BUNDLE"]).resolve()
    pytest.importorskip("PyInstaller", reason="PyInstaller is not installed (the [bundle] extra)")
    if shutil.which("git") is None or not (REPO / ".git").exists():
        pytest.skip("the build script lists the package's files with git")
    out = tmp_path_factory.mktemp("dist")
    env = {**os.environ, "PYTHON": sys.executable}
    _run(["bash", REPO / "packaging" / "build_bundle.sh", "--out", out], env=env, cwd=REPO, timeout=5000)
    exe = out / "evsort" / "evsort"
    assert exe.is_file() and os.access(exe, os.X_OK)
    return out / "evsort"


@pytest.fixture
def user_env(tmp_path):
    """A new user's environment: empty cache, offscreen Qt, no Python paths."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "NUMBA_", "EVSORT_"))}
    env.update(EVSORT_CACHE_DIR=str(tmp_path / "cache"), QT_QPA_PLATFORM="offscreen", NUMBA_NUM_THREADS="1",
               HOME=str(tmp_path / "home"), XDG_DATA_HOME=str(tmp_path / "data"))
    return env


def test_the_bundle_holds_what_it_needs_and_not_torch(bundle):
    internal = bundle / "_internal"
    plugins = {p.name for p in internal.rglob("platforms/*.so")}
    assert {"libqoffscreen.so", "libqxcb.so"} <= plugins
    demo = internal / "evsort" / "datasets" / "demo"
    for name in ("freefall_demo.aedat4", "conveyor_demo.aedat4", "freefall_demo.truth.json",
                 "models/balls_hats_svm.safetensors", "models/beans_hats_svm.safetensors"):
        assert (demo / name).is_file(), name
    assert {p.name for p in (internal / "evsort" / "inspection" / "presets").glob("*.toml")} >= {"conveyor.toml",
                                                                                                "freefall.toml"}
    assert list(internal.glob("evsort-*.dist-info/entry_points.txt"))
    assert not (internal / "torch").exists()
    assert any((internal / "numba_seed").rglob("*.nbi")), "the warm-up left no kernels to ship"
    for name in ("evsort.desktop", "evsort.png", "evsort.svg", "install-desktop.sh"):
        assert (bundle / name).is_file(), name


def test_bundled_plugins_list_sees_every_built_in_stage(bundle, user_env):
    declared = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["entry-points"]["evsort.stages"]
    listed = json.loads(_run([bundle / "evsort", "plugins", "list", "--json"], env=user_env))
    assert {s["name"] for s in listed} >= set(declared)
    assert not [s["name"] for s in listed if s["broken"]]


def test_bundled_gui_screenshot_offscreen(bundle, user_env, tmp_path):
    from PIL import Image

    rec = bundle / "_internal" / "evsort" / "datasets" / "demo" / "conveyor_demo.aedat4"
    shot = tmp_path / "shot.png"
    _run([bundle / "evsort", "gui", rec, "--config", "conveyor", "--screenshot", shot, "--at-ms", "200"],
         env=user_env)
    pixels = np.asarray(Image.open(shot).convert("RGB"))
    assert pixels.shape[0] > 300 and pixels.shape[1] > 400
    assert len(np.unique(pixels.reshape(-1, 3), axis=0)) > 50, "the screenshot is blank"
    # the first kernel cached copied this build's shipped seed into the new user's cache
    assert list((Path(user_env["EVSORT_CACHE_DIR"]) / "numba").glob("bundle-*/**/*.nbi"))


def test_bundled_demo_writes_results(bundle, user_env, tmp_path):
    out = _run([bundle / "evsort", "demo", "--out-dir", tmp_path / "demo"], env=user_env, cwd=tmp_path)
    assert "against the ground truth" in out and "results: " in out and "report: " in out
    lines = (tmp_path / "demo" / "results.csv").read_text().splitlines()
    assert lines[0].startswith("recording,object_id,")
    assert len(lines) - 1 >= 10  # the two demo recordings hold 7 balls and 6 beans
    assert (tmp_path / "demo" / "report.html").stat().st_size > 1000


def test_bundled_program_finds_a_plugin_in_its_plugin_folder(bundle, user_env, tmp_path):
    src = tmp_path / "src"
    shutil.copytree(PLUGIN, src, ignore=shutil.ignore_patterns("build", "*.egg-info"))
    folder = Path(user_env["XDG_DATA_HOME"]) / "evsort" / "plugins"
    _run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--no-index",
          "--target", folder, src], cwd=tmp_path)
    listed = json.loads(_run([bundle / "evsort", "plugins", "list", "--json"], env=user_env))
    assert "size_gate" in {s["name"] for s in listed}
    assert not next(s for s in listed if s["name"] == "size_gate")["broken"]
