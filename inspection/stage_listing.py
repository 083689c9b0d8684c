"""What ``evsort plugins list`` shows, remembered between runs.

Describing the stages means importing every plugin (numba kernels, pydantic schemas): about
a second. The description only changes when an installed distribution does, so it is kept
in the user's cache folder under a fingerprint of the installed distributions — their metadata
folders and the modification times of their ``RECORD`` files, and for editable installs that
declare stages the modification times of their source files — and read back in a few milliseconds.
Stages registered in-process are never cached.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from pathlib import Path
from urllib.parse import unquote, urlparse

from .user_dirs import user_cache_dir

ENTRY_POINT_GROUP = "evsort.stages"
_SKIP_DIRS = {".git", ".venv", "venv", "node_modules", "build", "dist", "__pycache__", ".hypothesis"}


def _editable_root(dist_info: Path) -> Path | None:
    """The source folder of an editable install (``direct_url.json``), else None."""
    try:
        info = json.loads((dist_info / "direct_url.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(info, dict) or not info.get("dir_info", {}).get("editable"):
        return None
    url = urlparse(info.get("url", ""))
    return Path(unquote(url.path)) if url.scheme == "file" else None


def _declares_stages(dist_info: Path, group: str) -> bool:
    try:
        return f"[{group}]" in (dist_info / "entry_points.txt").read_text(encoding="utf-8")
    except OSError:
        return False


def _source_stamp(root: Path) -> str:
    """Newest modification time and count of the ``.py`` files under an editable install's folder."""
    newest, count = 0, 0
    for folder, dirs, files in os.walk(root):
        dirs[:] = [d for d in dirs if d not in _SKIP_DIRS and not d.startswith(".")]
        for f in files:
            if f.endswith((".py", ".toml", ".cfg")):
                count += 1
                try:
                    newest = max(newest, os.stat(os.path.join(folder, f)).st_mtime_ns)
                except OSError:
                    pass
    return f"{newest}:{count}"


def _installed() -> list[tuple[str, str, int]]:
    """(path entry, metadata folder, its RECORD's modification time) of every distribution on ``sys.path``."""
    found = []
    for entry in dict.fromkeys(sys.path):
        try:
            with os.scandir(entry or ".") as it:
                names = sorted(e.name for e in it if e.name.endswith((".dist-info", ".egg-info")))
        except OSError:
            continue  # a zip file or a folder that does not exist
        for name in names:
            folder = os.path.join(entry or ".", name)
            try:
                mtime = os.stat(os.path.join(folder, "RECORD")).st_mtime_ns
            except OSError:
                mtime = 0
            found.append((entry, name, mtime))
    return found


def fingerprint(group: str = ENTRY_POINT_GROUP) -> str:
    """Changes whenever a distribution is installed, removed, upgraded or reinstalled, or an editable one edited.

    Costs a directory listing per ``sys.path`` entry and a stat per distribution (no metadata
    is parsed; ``importlib.metadata`` alone takes ~0.1 s to import), plus a walk of the source
    folder of each editable install that declares stages.
    """
    installed = _installed()
    roots = {}
    for entry, name, _ in installed:
        folder = Path(entry or ".") / name
        if name.endswith(".dist-info") and (folder / "direct_url.json").exists() and _declares_stages(folder, group):
            root = _editable_root(folder)
            if root is not None:
                roots[str(root)] = _source_stamp(root)
    blob = json.dumps([group, installed, sorted(roots.items())])
    return hashlib.sha256(blob.encode()).hexdigest()[:24]


def describe_stages(registry=None, *, cache: bool = True) -> list[dict]:
    """Every registered stage as :func:`~evsort.inspection.config_docs.describe_entry` describes it.

    ``registry`` defaults to the process-wide one; the cache is used only while no stage was
    registered in this process (with the registry module not even imported, none can be).
    """
    if registry is None and "evsort.inspection.registry" in sys.modules:
        registry = sys.modules["evsort.inspection.registry"].registry
    from_cache = cache and (registry is None or not registry.has_local())
    path = user_cache_dir() / "stages" / f"{fingerprint()}.json" if from_cache else None
    if path is not None:
        try:
            return json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            pass
    from .config_docs import describe_entry
    from .registry import registry as default_registry

    described = [describe_entry(e) for e in (registry or default_registry).entries()]
    if path is not None and not any(d["broken"] for d in described):  # a broken plugin may be fixed in place
        _store(path, described)
    return described


def _store(path: Path, described: list[dict]) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        for old in path.parent.glob("*.json"):
            old.unlink(missing_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(json.dumps(described), encoding="utf-8")
        os.replace(tmp, path)
    except OSError:
        pass  # a read-only cache folder only costs speed
