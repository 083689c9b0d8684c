"""numba's quick start: cached kernels, fresh compilations and SciPy keep working after it.

Each check runs in a fresh interpreter: :func:`quick_start` changes numba for the
whole process, which the test process must not inherit.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest


def _run(code: str, env: dict | None = None) -> str:
    out = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)], check=False, capture_output=True, text=True, timeout=300,
        env=env,
    )
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


def test_cached_kernels_and_fresh_compilations_after_quick_start(tmp_path):
    path = tmp_path / "k.py"
    # a module of its own, so the first run compiles and caches and the second loads from the cache
    path.write_text(textwrap.dedent("""
        import numba
        import numpy as np

        @numba.njit(cache=True)
        def total(a):
            out = np.empty(1, np.int64)  # allocates: needs numba's runtime
            out[0] = 0
            for v in a:
                out[0] += v
            return out[0]
    """))
    code = f"""
        import sys
        sys.path.insert(0, {str(tmp_path)!r})
        from evsort.inspection.numba_start import quick_start
        replaced = quick_start()
        import numpy as np
        import k
        print(replaced, k.total(np.arange(10, dtype=np.int64)), k.total._cache_hits.get(k.total.signatures[0], 0))
        import numba

        @numba.njit
        def dot(a, b):  # BLAS, found once the start is over
            return np.dot(a, b)

        a = np.arange(4.0).reshape(2, 2)
        print(dot(a, a).tolist())
        import scipy.linalg
        print(scipy.linalg.det(a))
    """
    # a kernel cache of this test's own: the user's cache may hold an index for the same path from an earlier run
    # in the same base folder (pytest reuses its numbered folders), which turned the first run into a cache hit
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    first = _run(code, env).splitlines()
    second = _run(code, env).splitlines()
    assert first[0] == "True 45 0"  # compiled (a cache miss)
    assert second[0] == "True 45 1"  # loaded from the cache by the replaced loader
    assert first[1] == second[1] == "[[2.0, 3.0], [6.0, 11.0]]"
    assert float(first[2]) == pytest.approx(-2.0)


def test_quick_start_is_idempotent_and_leaves_scipy_importable():
    out = _run("""
        import sys
        from evsort.inspection.numba_start import quick_start, started
        before = started()
        a, b = quick_start(), quick_start()
        blocking = any(type(f).__name__ == "_Unimportable" for f in sys.meta_path)
        print(before, started(), a == b, "scipy.linalg" in sys.modules, blocking)
        import scipy.linalg  # noqa: F401
    """)
    assert out == "False True True False False"
