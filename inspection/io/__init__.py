"""Readers and writers of event recordings, one module per format.

Importing this package registers every built-in format. Use
:func:`open_recording` and :func:`open_writer`.
"""

from importlib import import_module

from .base import (
    READERS,
    WRITERS,
    Reader,
    StreamInfo,
    Writer,
    detect_format,
    open_recording,
    open_writer,
    register_reader,
    register_writer,
)

# One module per format; each registers its reader and/or writer on import.
_BUILTIN_MODULES: tuple[str, ...] = (
    "aedat2",
    "aedat3",
    "aedat4",
    "text",
    "numpy_files",
    "atis_bin",
    "event_stream",
    "evsort_hdf5",
    "rosbag2",
    "evt2",
    "evt3",
    "dat",
    "prophesee_hdf5",
)

for _m in _BUILTIN_MODULES:
    import_module(f"evsort.inspection.io.{_m}")

__all__ = [
    "READERS",
    "WRITERS",
    "Reader",
    "StreamInfo",
    "Writer",
    "detect_format",
    "open_recording",
    "open_writer",
    "register_reader",
    "register_writer",
]
