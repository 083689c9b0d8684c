"""Named columns of float64 rows that numba kernels index with integer constants.

numba kernels index plain arrays with module-level integer constants (frozen into the compiled code). A
:class:`Layout` declares such a row once, as a tuple of ``(name, width)`` fields; a module unpacks the index
constants from :meth:`Layout.offsets` and checks them with :meth:`Layout.verify` at import, and
:meth:`Layout.describe` names the values of a row when debugging. The tracker's tables and parameter vector
(``plugins/tracking/_layout.py``), the CBW segment table (``plugins/windows/_contrast.py``) and the simulator's
settings vectors (``datasets/synthetic``) are declared with it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

__all__ = ["Layout"]


class Layout:
    """Columns of a row: each field a name and a width (1 for a scalar).

    Parameters
    ----------
    name : str
        What the rows are (used in error messages).
    fields : sequence of str or (str, int)
        The fields in column order; a bare name has width 1.
    """

    def __init__(self, name: str, fields: Sequence[str | tuple[str, int]]):
        self.name = name
        self.fields: tuple[tuple[str, int], ...] = tuple(
            (f, 1) if isinstance(f, str) else (f[0], int(f[1])) for f in fields
        )
        self._offset: dict[str, int] = {}
        at = 0
        for field, width in self.fields:
            if field in self._offset:
                raise ValueError(f"layout {name}: field {field!r} declared twice")
            self._offset[field] = at
            at += width
        #: Columns of a row.
        self.size = at

    def offsets(self) -> tuple[int, ...]:
        """The first column of every field, in declared order (unpack into the index constants)."""
        return tuple(self._offset[f] for f, _ in self.fields)

    def offset(self, field: str) -> int:
        """First column of ``field``."""
        return self._offset[field]

    def verify(self, constants: Mapping[str, object], prefix: str = "") -> None:
        """Check that ``constants`` (a module's globals) hold ``prefix + FIELD.upper()`` = offset for every field.

        Guards against a field added to the layout but not to the unpacking of
        :meth:`offsets` (or the other way round), which would shift every
        constant after it.
        """
        for field, _ in self.fields:
            key = prefix + field.upper()
            if constants.get(key) != self._offset[field]:
                at = self._offset[field]
                got = constants.get(key)
                raise RuntimeError(f"layout {self.name}: constant {key} is {got!r}, field {field!r} is at {at}")

    def pack(self, **values: float) -> np.ndarray:
        """A row with every scalar field set by name (all of them must be given)."""
        missing = [f for f, w in self.fields if f not in values]
        extra = [k for k in values if k not in self._offset]
        if missing or extra:
            raise ValueError(f"layout {self.name}: missing {missing}, unknown {extra}")
        row = np.zeros(self.size)
        for field, width in self.fields:
            row[self._offset[field] : self._offset[field] + width] = values[field]
        return row

    def describe(self, row) -> dict[str, float | list[float]]:
        """The values of one row by field name (vectors as lists), for debugging and tests."""
        row = np.asarray(row, dtype=np.float64)
        if row.shape != (self.size,):
            raise ValueError(f"layout {self.name}: a row has {self.size} columns, got shape {row.shape}")
        out: dict[str, float | list[float]] = {}
        for field, width in self.fields:
            a = self._offset[field]
            out[field] = float(row[a]) if width == 1 else row[a : a + width].tolist()
        return out
