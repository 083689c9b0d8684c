"""The product's own error types.

Every user mistake (bad file, bad parameter, unknown plugin) surfaces as one of
these; the CLI prints ``str(err)`` on one line and exits with code 2.
"""

from __future__ import annotations

import os


class EvsortError(Exception):
    """Base class of every error evsort reports to a user."""

    exit_code = 2


class FormatError(EvsortError):
    """A file cannot be read: wrong format, truncated, corrupt or inconsistent.

    Parameters
    ----------
    path : str or os.PathLike
        The file.
    reason : str
        What is wrong, in words a user understands.
    offset : int, optional
        Byte offset where the problem was found.
    line : int, optional
        1-based line number (text formats) instead of a byte offset.
    """

    def __init__(self, path, reason: str, *, offset: int | None = None, line: int | None = None):
        self.path = os.fspath(path) if path is not None else None
        # one line, whatever a library's message holds (the CLI prints one line per error)
        self.reason = " ".join(str(reason).split())
        self.offset = offset
        self.line = line
        where = ""
        if line is not None:
            where = f" line {line}:"
        elif offset is not None:
            where = f" byte {offset}:"
        super().__init__(f"{self.path}:{where} {self.reason}")


class ConfigError(EvsortError):
    """An invalid configuration value, preset or pipeline file."""


class PluginError(EvsortError):
    """An unknown stage name, a plugin that fails to load, or a stage that raised."""
