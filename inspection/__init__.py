"""evsort's engine: event model, I/O, stage protocol, pipeline and runner (no front end, no Qt here).

The names below load on first use (PEP 562), so ``import evsort.inspection`` — and with it
``evsort --help`` — does not import numba.
"""

import os as _os
import sys as _sys

from .errors import ConfigError, EvsortError, FormatError, PluginError
from .user_dirs import user_cache_dir as _user_cache_dir

# numba caches compiled kernels beside their source by default, which fails or is skipped where the install
# folder is read-only (a system or bundled install): keep them in the user's cache folder instead. A
# NUMBA_CACHE_DIR set by the user wins; numba reads it when it is first imported.
_os.environ.setdefault("NUMBA_CACHE_DIR", str(_user_cache_dir() / "numba"))
if "numba" in _sys.modules:  # imported before evsort: tell its config directly
    _sys.modules["numba"].config.CACHE_DIR = _os.environ["NUMBA_CACHE_DIR"]

__version__ = "0.1.0"

_EVENT_TYPES = ("Events", "Frames", "Imu", "Triggers")

__all__ = ["EvsortError", "FormatError", "ConfigError", "PluginError", *_EVENT_TYPES, "__version__"]


def __getattr__(name: str):
    if name in _EVENT_TYPES:
        from . import events

        return getattr(events, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
