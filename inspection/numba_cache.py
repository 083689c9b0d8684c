"""numba's on-disk cache, made safe for kernels that call kernels of other files."""

from __future__ import annotations

import os


def drop_stale_cache(dispatchers, sources) -> None:
    """Make the cached machine code of ``dispatchers`` stale when one of the files ``sources`` changes.

    numba invalidates a cached function only when its *own* file changes, yet
    the cached code embeds every kernel it calls and every global it reads
    (numba's documented caching limitation): a kernel that calls another
    module's kernels would go on running their old compiled code after that
    module is edited. The cache's source stamp (numba keeps the file's
    modification time and size, and recompiles when they differ) becomes the
    stamps of the dispatcher's own file and of ``sources``. Call at import,
    before the first call of the dispatchers. Uses a numba internal; without it
    the plain per-file rule applies (``test_a_changed_callee_file_drops_the_callers_cache``
    notices).
    """
    for disp in dispatchers:
        cache_file = getattr(getattr(disp, "_cache", None), "_cache_file", None)
        if cache_file is None or not hasattr(cache_file, "_source_stamp"):
            continue  # caching off, or numba's internals moved
        files = (disp.py_func.__code__.co_filename, *sources)
        try:
            cache_file._source_stamp = tuple((st.st_mtime, st.st_size) for st in map(os.stat, files))
        except OSError:
            continue


def cached_kernels(namespace: dict) -> list:
    """The dispatchers with an on-disk cache among a module's globals (pass ``globals()``)."""
    return [v for v in list(namespace.values()) if getattr(getattr(v, "_cache", None), "_cache_file", None) is not None]
