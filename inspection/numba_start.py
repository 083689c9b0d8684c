"""A quicker numba start for processes that run kernels from the on-disk cache.

numba's first kernel call in a process costs far more than loading the kernel's
machine code. Measured on the 2-core test machine (CPU seconds, ``evsort filter``
on an 8.2 M-event AEDAT4 file, whose first calls load the reader's cached
kernels): 0.85 s without this module, 0.19 s with it. Two things make up the
difference, and :func:`quick_start` removes both:

* numba probes for BLAS by importing ``scipy.linalg`` (``numba.np.arraymath``
  asks ``numba.np.linalg.ensure_blas``), which with SciPy 1.17 imports
  ``numpy.f2py`` and SciPy's array-API layer: ~0.4 s here. evsort's kernels use
  no BLAS. The probe runs while ``scipy.linalg`` cannot be imported, so numba
  settles on "no BLAS" for ``np.correlate``/``np.convolve`` (a plain loop, the
  same results); ``np.dot`` and ``np.linalg`` probe again when a kernel using them
  compiles, and find SciPy then. ``import numba`` also imports ``scipy`` only to
  check its version; that is skipped the same way when numba is not yet imported.
* Before loading a cached kernel numba refreshes its whole compilation target —
  imports and installs every implementation registry (~0.3 s here) — although
  cached machine code needs only numba's runtime and the C symbols it links
  against. The loader is replaced by one that sets up just those; a compilation
  (a cache miss) still refreshes the target itself (``numba.core.compiler``).

Both are process-wide, so only a front end that owns its process calls
:func:`quick_start` (the command line does, for the commands that run kernels);
a library import of evsort leaves numba as it is. The replacement uses numba
internals and is skipped (numba's own loader stays) when they are not as expected.
"""

from __future__ import annotations

import sys
from importlib.abc import MetaPathFinder

__all__ = ["quick_start", "started"]

#: modules numba imports only to probe for them (see the module docstring)
_PROBED = ("scipy", "scipy.linalg")

_started = False
_replaced = False


class _Unimportable(MetaPathFinder):
    """Makes the named modules fail to import while it sits on ``sys.meta_path``."""

    def __init__(self, names):
        self.names = frozenset(names)

    def find_spec(self, name, path=None, target=None):
        if name in self.names:
            raise ModuleNotFoundError(f"{name} is not imported while numba starts", name=name)


def _load_cached_overload(self, sig, target_context):
    """numba's ``Cache.load_overload`` without its refresh of the whole compilation target."""
    import numba.cpython.hashing  # noqa: F401  (puts the hash secret's symbols into LLVM's table)
    from numba.core.runtime import nrt

    nrt.rtsys.initialize(target_context)  # the memory-management runtime the machine code links against
    with self._guard_against_spurious_io_errors():
        return self._load_overload(sig, target_context)


def _replace_cache_loader() -> bool:
    try:
        from numba.core import caching
        from numba.core.runtime import nrt
    except ImportError:
        return False
    cache = getattr(caching, "Cache", None)
    needed = ("load_overload", "_load_overload", "_guard_against_spurious_io_errors")
    if cache is None or not all(hasattr(cache, n) for n in needed) or not hasattr(nrt.rtsys, "initialize"):
        return False
    cache.load_overload = _load_cached_overload
    return True


def quick_start() -> bool:
    """Import numba and make its cached kernels load quickly (see the module docstring); idempotent.

    Returns
    -------
    bool
        Whether numba's cache loader was replaced (False: numba's internals are
        not as expected, and only the BLAS probe was skipped).
    """
    global _started, _replaced
    if _started:
        return _replaced
    blocker = _Unimportable(n for n in _PROBED if n not in sys.modules)
    sys.meta_path.insert(0, blocker)
    try:
        import numba
        import numba.np.arraymath  # noqa: F401  (probes for BLAS once per process, at import)
    finally:
        sys.meta_path.remove(blocker)
    _started, _replaced = True, _replace_cache_loader()
    return _replaced


def started() -> bool:
    """Whether :func:`quick_start` ran in this process."""
    return _started
