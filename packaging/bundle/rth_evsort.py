"""Runtime hook of the desktop bundle (runs before ``evsort_main``).

* numba's kernel cache: :mod:`evsort_bundle_cache` locates it by the file's place in the bundle (numba's own
  locators follow for files outside it). A ``NUMBA_CACHE_LOCATOR_CLASSES`` the user set wins.
* Third-party stages: a frozen program ignores ``PYTHONPATH``, so plugin packages are found on
  ``EVSORT_PLUGIN_PATH`` (folders, ``os.pathsep``-separated) and in ``<user data>/evsort/plugins``
  (``pip install --target`` there); their ``*.dist-info`` entry points are then seen like the built-in ones.
* Qt: without a display the program falls back to the offscreen platform only when asked
  (``QT_QPA_PLATFORM``); nothing is set here so that a desktop session gets xcb or wayland.
"""

import os
import sys
from pathlib import Path

os.environ.setdefault(
    "NUMBA_CACHE_LOCATOR_CLASSES",
    "evsort_bundle_cache.BundleCacheLocator,UserProvidedCacheLocator,InTreeCacheLocator,UserWideCacheLocator",
)


def _plugin_folders() -> list[str]:
    data = Path(os.environ.get("XDG_DATA_HOME") or Path.home() / ".local" / "share")
    if sys.platform == "win32":
        data = Path(os.environ.get("APPDATA") or Path.home() / "AppData" / "Roaming")
    elif sys.platform == "darwin":
        data = Path.home() / "Library" / "Application Support"
    folders = [p for p in os.environ.get("EVSORT_PLUGIN_PATH", "").split(os.pathsep) if p]
    return folders + [str(data / "evsort" / "plugins")]


for _folder in _plugin_folders():
    if os.path.isdir(_folder) and _folder not in sys.path:
        sys.path.append(_folder)  # after the bundle: a plugin cannot replace a bundled module
