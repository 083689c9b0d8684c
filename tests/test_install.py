"""The built wheel installs under the one namespace ``evsort`` and shadows nothing.

Builds a wheel of the working tree (its tracked and not-ignored files, copied
so no stale ``build/`` leaks in), installs it into a fresh virtual environment
whose dependencies come from the test's own environment, puts a package named
``datasets`` on the path and imports ``evsort.datasets``, ``evsort.inspection``
and the plain ``datasets`` side by side, from outside the repository.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
TOP_LEVEL_FOLDERS = ("datasets", "app", "plugins", "inspection")


def _run(cmd, **kw):
    res = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=600, **kw)
    assert res.returncode == 0, f"{' '.join(map(str, cmd))} failed:\n{res.stdout[-3000:]}\n{res.stderr[-3000:]}"
    return res


def _copy_tree(dst: Path) -> None:
    files = _run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"], cwd=REPO).stdout.split("\0")
    for rel in filter(None, files):
        src = REPO / rel
        if src.is_file():
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / rel)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    if shutil.which("git") is None or not (REPO / ".git").exists():
        pytest.skip("needs the git work tree to list the package's files")
    src = tmp_path_factory.mktemp("src")
    _copy_tree(src)
    out = tmp_path_factory.mktemp("wheel")
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", out, src])
    (whl,) = out.glob("evsort-*.whl")
    return whl


def test_wheel_holds_only_the_evsort_namespace(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names}
    assert {t for t in tops if not t.endswith(".dist-info")} == {"evsort"}
    for folder in TOP_LEVEL_FOLDERS:
        assert not any(n.startswith(f"{folder}/") for n in names)
        assert any(n.startswith(f"evsort/{folder}/") for n in names), f"evsort.{folder} missing from the wheel"
    assert not any(n.startswith("tests/") or "/tests/" in n for n in names)
    dist = next(t for t in tops if t.endswith(".dist-info"))
    entry_points = zipfile.ZipFile(wheel).read(f"{dist}/entry_points.txt").decode()
    assert "evsort = evsort.app.cli.main:main" in entry_points


def test_installed_wheel_imports_beside_a_package_named_datasets(wheel, tmp_path):
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", "--system-site-packages", "--without-pip", venv])
    py = venv / "bin" / "python"
    site = Path(_run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]).stdout.strip())
    # Dependencies come from this environment: its site-packages as a plain path entry, so
    # its .pth files (the editable install of evsort among them) are not run there.
    (site / "outer_env.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    _run([sys.executable, "-m", "pip", "--python", py, "install", "--no-deps", "--no-index", "-q", wheel])

    shadow = tmp_path / "shadow" / "datasets"
    shadow.mkdir(parents=True)
    (shadow / "__init__.py").write_text('WHO = "the plain datasets package"\n')
    probe = (
        "import datasets, evsort.datasets, evsort.inspection, evsort.inspection.io, evsort.plugins, "
        "evsort.app.cli.main\n"
        "assert datasets.WHO == 'the plain datasets package', datasets.__file__\n"
        "import os, sys\n"
        "for m in (evsort.datasets, evsort.inspection, evsort.plugins):\n"
        "    assert os.path.realpath(m.__path__[0]).startswith(os.path.realpath(sys.prefix)), m.__path__\n"
        "print('ok', evsort.inspection.__version__)\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    env["PYTHONPATH"] = str(shadow.parent)
    res = _run([py, "-c", probe], cwd=tmp_path, env=env)
    assert res.stdout.startswith("ok ")
    version = _run([venv / "bin" / "evsort", "--version"], cwd=tmp_path, env=env)
    assert version.stdout.startswith("evsort ")
