"""What ``evsort plugins list`` shows, remembered between runs.

Describing the stages means importing every plugin (numba kernels, pydantic schemas): about
a second. The description only changes when an installed distribution does, so it is kept
in the user's cache folder under a fingerprint of the ``evsort.stages`` distributions — name,
version, and for editable installs the modification times of their source files — and
read back in a few milliseconds. Stages registered in-process are never cached.
"""

from __future__ import annotations

import hashlib
import importlib.metadata as md
import json
import os
import sys
from pathlib import Path
from urllib.parse import unquote, urlparse

from .user_dirs import user_cache_dir

ENTRY_POINT_GROUP = "evsort.stages"
_SKIP_DIRS = {".git", ".venv", "venv", "node_modules", "build", "dist", "__pycache__", ".hypothesis"}


def _editable_root(dist: md.Distribution) -> Path | None:
    try:
        info = json.loads(dist.read_text("direct_url.json") or "{}")
    except ValueError:
        return None
    if not info.get("dir_info", {}).get("editable"):
        return None
    url = urlparse(info.get("url", ""))
    return Path(unquote(url.path)) if url.scheme == "file" else None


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


def fingerprint(group: str = ENTRY_POINT_GROUP) -> str:
    """Changes whenever a distribution that declares stages is installed, removed, upgraded or edited."""
    parts, dists = [], {}
    for ep in md.entry_points(group=group):
        dist = ep.dist
        name = f"{dist.metadata['Name']} {dist.version}" if dist is not None else "?"
        parts.append(f"{ep.name}={ep.value}@{name}")
        if dist is not None:
            dists[name] = dist
    roots = {}
    for dist in dists.values():
        root = _editable_root(dist)
        if root is not None:
            roots[str(root)] = _source_stamp(root)
    blob = json.dumps([sorted(parts), sorted(roots.items())])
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
