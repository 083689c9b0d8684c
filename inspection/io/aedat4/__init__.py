"""AEDAT 4.0 (iniVation DV / dv-processing): reader, writer and reader benchmark.

Importing this package registers the ``aedat4`` reader and writer. The decoder
is self-contained (numpy + numba + lz4/zstandard); dv-processing is only the
reference the tests and :func:`bench_aedat4` compare against.
"""

from evsort.inspection.io.aedat4.bench import bench_aedat4
from evsort.inspection.io.aedat4.reader import MAGIC, Aedat4Reader
from evsort.inspection.io.aedat4.writer import Aedat4Writer

__all__ = ["MAGIC", "Aedat4Reader", "Aedat4Writer", "bench_aedat4"]
