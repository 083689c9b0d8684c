"""AEDAT 4.0 (iniVation DV / dv-processing): reader and writer.

Importing this package registers the ``aedat4`` reader and writer. The decoder
is self-contained (numpy + numba + lz4/zstandard); dv-processing is only the
reference the tests and ``evsort bench readers`` compare against.
"""

from .reader import MAGIC, Aedat4Reader
from .writer import Aedat4Writer

__all__ = ["MAGIC", "Aedat4Reader", "Aedat4Writer"]
