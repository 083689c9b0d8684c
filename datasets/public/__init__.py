"""Loaders for public event data sets a user may have on disk, in their published folder layouts.

Each loader yields ``(Events, label)`` lazily, one file at a time, through
:func:`evsort.inspection.io.open_recording`; nothing is downloaded.
"""

from .layouts import NCaltech101, NCars, NMnist
from .tree import ClassFolderTree

__all__ = ["ClassFolderTree", "NCaltech101", "NCars", "NMnist"]
