# PyInstaller spec of the evsort desktop bundle (one folder: GUI and CLI in one executable).
# Run by packaging/build_bundle.sh, which first installs evsort's wheel into EVSORT_BUNDLE_SITE
# (a plain, non-editable install: real files and a dist-info with the entry points).
# Choices and their reasons: docs/packaging.md.
import hashlib
import json
import os
import sys
from pathlib import Path

from PyInstaller.utils.hooks import collect_data_files

HERE = Path(SPECPATH)
SITE = Path(os.environ["EVSORT_BUNDLE_SITE"]).resolve()
WORK = Path(os.environ.get("EVSORT_BUNDLE_WORK", HERE)).resolve()
(DIST_INFO,) = SITE.glob("evsort-*.dist-info")

# Every evsort module, from the installed files: stages are loaded through entry points, which
# PyInstaller's import analysis cannot follow.
modules, datas, digest = [], [], hashlib.sha256()
for f in sorted((SITE / "evsort").rglob("*")):
    if not f.is_file() or "__pycache__" in f.parts:
        continue
    rel = f.relative_to(SITE)
    digest.update(str(rel).encode() + f.read_bytes())
    if f.suffix == ".py":
        parts = list(rel.with_suffix("").parts)
        modules.append(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    else:  # presets, demo recordings and their truth, bundled models, style sheets, icons
        datas.append((str(f), str(rel.parent)))
datas.append((str(DIST_INFO), DIST_INFO.name))  # `evsort plugins list` reads the entry points from here

version = DIST_INFO.name[len("evsort-"):-len(".dist-info")]
info = WORK / "bundle_info.json"
info.write_text(json.dumps({"id": f"{version}-{digest.hexdigest()[:12]}", "version": version}))
datas.append((str(info), "."))
datas += collect_data_files("pyqtgraph", includes=["**/*.png", "**/*.svg"])

# Not in the bundle (docs/packaging.md): torch (~750 MB; the demo and the GUI's default model are
# HATS + linear SVM, numpy only), the rerun viewer (~530 MB), dask (cluster runs use a pip install),
# the benchmark peers and the test tools.
excludes = [
    "torch", "torchvision", "onnx", "onnxruntime", "rerun", "rerun_bindings", "rerun_cli", "dask", "distributed",
    "dv_processing", "faery", "tonic", "expelliarmus", "matplotlib", "IPython", "jupyter_client",
    "pytest", "hypothesis", "_pytest", "pytestqt", "mypy", "ruff", "tkinter", "rosbags", "hdf5plugin",
]

a = Analysis(
    [str(HERE / "evsort_main.py")],
    pathex=[str(SITE), str(HERE)],
    binaries=[],
    datas=datas,
    # numba probes BLAS through scipy.linalg's Cython modules (its PyInstaller hook excludes scipy)
    hiddenimports=modules + ["evsort_bundle_cache", "scipy.linalg.cython_blas", "scipy.linalg.cython_lapack"],
    hookspath=[],
    runtime_hooks=[str(HERE / "rth_evsort.py")],
    excludes=excludes,
    # evsort as .py files on disk, not bytecode in the archive: numba caches a kernel only when its
    # source file exists, and keys the cache by it (evsort_bundle_cache.py)
    module_collection_mode={"evsort": "py", "evsort_bundle_cache": "py"},
    noarchive=False,
)
pyz = PYZ(a.pure)
exe = EXE(
    pyz,
    a.scripts,
    [],
    exclude_binaries=True,
    name="evsort",
    console=True,  # one program for the terminal and the desktop entry (which sets Terminal=false)
    strip=False,
    upx=False,
)
coll = COLLECT(exe, a.binaries, a.datas, strip=False, upx=False, name="evsort")
