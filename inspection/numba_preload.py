"""Load the cached machine code of the plugins' kernels before the first packet.

numba loads a cached kernel lazily, at its first call: reading the cache file,
rebuilding the compiled library and linking it costs a few to tens of
milliseconds per kernel. In a sorting run those first calls fall on the first
objects, so their processing latency (packet arrival → decision) carried the
loading of every window, representation, classifier and sorter kernel: p99
167–247 ms in a whole process against 7–12 ms warm. :func:`preload_kernels`
loads them up front — every specialisation on disk of every kernel defined in
the given modules that no other kernel of its module calls (a callee is compiled
into its caller's library, so loading it on its own is wasted: on the free-fall
pipeline 17 loads instead of 53, +0.1 instead of +0.4 CPU s of start-up) — so
that this cost is start-up, not latency.

Only what the cache holds for the current source is loaded (the cache's own
index key is checked first); nothing is compiled here. A kernel with no cache
entry yet compiles at its first call as before (``evsort warmup`` fills the
cache once after install). Each module is visited once per process.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass

__all__ = ["PreloadReport", "preload_kernels"]

#: Default modules: the built-in plugins (the runner passes the packages of its tracker and sorters).
PLUGIN_PREFIXES = ("evsort.plugins.",)

_visited: set[str] = set()


@dataclass
class PreloadReport:
    """What one :func:`preload_kernels` call did."""

    modules: int = 0
    kernels: int = 0
    loaded: int = 0
    seconds: float = 0.0


def _cached_signatures(dispatcher) -> list:
    """The argument types of the cache entries that match this kernel's current source and machine."""
    cache = getattr(dispatcher, "_cache", None)
    index_file = getattr(cache, "_cache_file", None)
    if index_file is None or not hasattr(index_file, "_load_index") or not hasattr(cache, "_index_key"):
        return []  # a kernel without cache=True, or numba internals not as expected
    try:
        index = index_file._load_index()
        codegen = dispatcher.targetctx.codegen()
        return [key[0] for key in index if key == cache._index_key(key[0], codegen)]
    except Exception:  # noqa: BLE001 - an unreadable index only means the kernel loads at its first call
        return []


def preload_kernels(prefixes: tuple[str, ...] = PLUGIN_PREFIXES) -> PreloadReport:
    """Load every cached specialisation of the kernels in the imported modules named ``prefixes...``.

    Does nothing while numba is not imported (then no kernel was defined).
    """
    report = PreloadReport()
    if "numba" not in sys.modules:
        return report
    from numba.core.dispatcher import Dispatcher

    t0 = time.perf_counter()
    for name, module in list(sys.modules.items()):
        if name in _visited or not name.startswith(prefixes) or module is None:
            continue
        _visited.add(name)
        report.modules += 1
        kernels = [obj for obj in list(vars(module).values())
                   if isinstance(obj, Dispatcher) and getattr(obj, "__module__", None) == name]
        # a kernel that another kernel of its module calls is compiled into that caller's library; loading it on
        # its own (numba caches callees too) costs as much as a root and is rarely needed: roots only
        called = {callee for k in kernels for callee in getattr(k.py_func, "__code__", None).co_names}
        for obj in kernels:
            if obj.py_func.__name__ in called:
                continue
            report.kernels += 1
            for sig in _cached_signatures(obj):
                if tuple(sig) in obj.overloads:
                    continue
                try:
                    obj.compile(tuple(sig))  # found in the cache: loaded, not compiled (the key matched)
                    report.loaded += 1
                except Exception:  # noqa: BLE001 - the kernel then loads (or fails) at its first call as before
                    pass
    report.seconds = time.perf_counter() - t0
    return report
