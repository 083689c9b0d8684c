"""numba's on-disk kernel cache for the frozen desktop bundle.

numba keys its cache folders by the absolute folder of each source file, so a
cache made where the bundle was built is never found once the bundle is unpacked
somewhere else. :class:`BundleCacheLocator` keys them by the source file's place
*inside* the bundle instead: ``<NUMBA_CACHE_DIR>/bundle-<id>/<folder in the bundle>``,
where ``<id>`` names this build (``bundle_info.json``), so two bundles never share
stale kernels. The stamps numba compares stay those of the source files (their
modification times, which the build fixes, or their content).

The build warms the cache with the bundled program and ships it as
``numba_seed/``; the first kernel a process caches copies that seed into the
user's cache folder if this build's folder is not there yet. numba's cache
entries are keyed by CPU (name and features): on the build machine's kind of CPU
every seeded kernel loads at once, on another one numba misses, compiles and adds
its own entries beside the seed's (the slow first start of a pip install, once).

The runtime hook ``rth_evsort.py`` puts this class first in
``NUMBA_CACHE_LOCATOR_CLASSES``; files outside the bundle (a plugin on
``EVSORT_PLUGIN_PATH``) fall through to numba's own locators.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
from pathlib import Path

from numba.core import config
from numba.core.caching import UserProvidedCacheLocator

BUNDLE = Path(getattr(sys, "_MEIPASS", Path(__file__).resolve().parent))
_seeded: set[str] = set()


def bundle_id() -> str:
    """This build's id from ``bundle_info.json`` (evsort version and a hash of the sources)."""
    try:
        return json.loads((BUNDLE / "bundle_info.json").read_text(encoding="utf-8"))["id"]
    except (OSError, ValueError, KeyError):
        return "unknown"


def cache_root() -> Path:
    """``<NUMBA_CACHE_DIR>/bundle-<id>``: every kernel of this build is cached below it."""
    return Path(config.CACHE_DIR) / f"bundle-{bundle_id()}"


def seed_cache(root: Path) -> None:
    """Copy the shipped ``numba_seed/`` to ``root`` once, if ``root`` does not exist yet (atomic rename)."""
    seed = BUNDLE / "numba_seed"
    if str(root) in _seeded or root.exists() or not seed.is_dir():
        _seeded.add(str(root))
        return
    _seeded.add(str(root))
    tmp = root.with_name(f"{root.name}.{os.getpid()}.tmp")
    try:
        shutil.copytree(seed, tmp)
        os.replace(tmp, root)
    except OSError:  # another process seeded it first, or the cache folder is read-only: compile instead
        shutil.rmtree(tmp, ignore_errors=True)


class BundleCacheLocator(UserProvidedCacheLocator):
    """Caches kernels of files inside the bundle under a folder named by their place in the bundle."""

    def __init__(self, py_func, py_file):
        super().__init__(py_func, py_file)
        rel = Path(py_file).resolve().parent.relative_to(BUNDLE.resolve())
        self._cache_path = str(cache_root() / rel)

    def get_source_stamp(self):
        # numba hashes sys.executable when frozen (the same small launcher for every build): hash the source
        st = os.stat(self._py_file)
        return hashlib.sha256(Path(self._py_file).read_bytes()).hexdigest() + f":{st.st_size}"

    def ensure_cache_path(self):
        seed_cache(cache_root())
        super().ensure_cache_path()

    @classmethod
    def from_function(cls, py_func, py_file):
        if not config.CACHE_DIR:
            return None
        try:
            Path(py_file).resolve().relative_to(BUNDLE.resolve())
        except ValueError:
            return None  # not a file of the bundle
        return super().from_function(py_func, py_file)
