"""preload_kernels: a kernel's cached specialisations load before its first call, and nothing compiles."""

from __future__ import annotations

import json
import os
import subprocess
import sys

KERNEL = '''
import numba
import numpy as np


@numba.njit(cache=True)
def total(a):
    s = 0.0
    for v in a:
        s += v
    return s
'''

PROBE = """
import json, sys
import numpy as np
import preload_probe_pkg.kernels as k
from evsort.inspection.numba_preload import preload_kernels
if sys.argv[1] == "call":
    k.total(np.ones(3)); k.total(np.ones(3, np.int64))  # two specialisations into the cache
    print(json.dumps({}))
else:
    report = preload_kernels(("preload_probe_pkg.",))
    again = preload_kernels(("preload_probe_pkg.",))  # each module once per process
    loaded = len(k.total.signatures)
    value = k.total(np.arange(4.0))
    print(json.dumps({"loaded": report.loaded, "kernels": report.kernels, "again": again.modules,
                      "signatures": loaded, "misses": sum(k.total._cache_misses.values()),
                      "hits": sum(k.total._cache_hits.values()), "value": value}))
"""


def _run(tmp_path, *args) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tmp_path), "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    res = subprocess.run([sys.executable, "-c", PROBE, *args], capture_output=True, text=True, env=env, timeout=600)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout.strip().splitlines()[-1])


def test_cached_specialisations_load_up_front_without_compiling(tmp_path):
    pkg = tmp_path / "preload_probe_pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "kernels.py").write_text(KERNEL)
    # an empty cache: nothing to load; the call compiles (and caches the float64 specialisation)
    assert _run(tmp_path, "fresh") == {"loaded": 0, "kernels": 1, "again": 0, "signatures": 0, "misses": 1,
                                      "hits": 0, "value": 6.0}
    _run(tmp_path, "call")
    got = _run(tmp_path, "preload")
    assert got == {"loaded": 2, "kernels": 1, "again": 0, "signatures": 2, "misses": 0, "hits": 2, "value": 6.0}
