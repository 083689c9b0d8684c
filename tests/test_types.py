"""mypy over the four packages, with ``evsort.*`` resolved from the files (packaging/link_tree.py)."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "packaging"))
from link_tree import link_tree  # noqa: E402


def _mypy(src: Path, *targets: str) -> subprocess.CompletedProcess:
    if importlib.util.find_spec("mypy") is None:
        pytest.fail("mypy is missing: install the dev extra (bash packaging/setup.sh dev)")
    env = {**os.environ, "MYPYPATH": str(src)}
    cmd = [sys.executable, "-m", "mypy", "--config-file", str(REPO / "pyproject.toml"), "--cache-dir",
           str(src.parent / "mypy_cache"), "--python-executable", sys.executable, *targets]
    return subprocess.run(cmd, capture_output=True, text=True, cwd=src, env=env, timeout=1400)


@pytest.mark.slow
@pytest.mark.timeout(1500)  # ~80 CPU s on one idle core; a loaded machine takes several times that
def test_mypy_resolves_every_evsort_import(tmp_path):
    res = _mypy(link_tree(tmp_path / "src"), "-p", "evsort")
    assert res.returncode == 0, res.stdout[-6000:] + res.stderr[-2000:]


def test_mypy_fails_on_an_unresolved_evsort_import(tmp_path):
    """The configuration is lenient, not blind: a module importing a missing evsort module is an error."""
    src = link_tree(tmp_path / "src")
    probe = src / "probe.py"
    probe.write_text(
        "from evsort.inspection.no_such_module import thing\nfrom evsort.inspection.errors import EvsortError\n"
    )
    res = _mypy(src, str(probe))
    assert res.returncode == 1, res.stdout
    missing = 'Cannot find implementation or library stub for module named "evsort.inspection.no_such_module"'
    assert missing in res.stdout
    assert res.stdout.count("error:") == 1, res.stdout
