"""Where evsort keeps per-user files: compiled kernels and listings (cache), settings (config)."""

from __future__ import annotations

import os
import sys
from pathlib import Path


def user_cache_dir() -> Path:
    """``$EVSORT_CACHE_DIR``, else the platform's user cache folder + ``evsort`` (not created here)."""
    if os.environ.get("EVSORT_CACHE_DIR"):
        return Path(os.environ["EVSORT_CACHE_DIR"])
    if sys.platform == "win32":
        base = Path(os.environ.get("LOCALAPPDATA") or Path.home() / "AppData" / "Local")
        return base / "evsort" / "Cache"
    if sys.platform == "darwin":
        return Path.home() / "Library" / "Caches" / "evsort"
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "evsort"
