"""Named columns of the float64 rows the tracker's numba kernels share, and the tuples of arrays they pass.

numba kernels index plain arrays with module-level integer constants (frozen
into the compiled code). Each layout is declared once here as a tuple of
``(name, width)`` fields; the index constants are unpacked from it (in the
declared order, checked by :meth:`~evsort.inspection.layout.Layout.verify` at import) and
:meth:`~evsort.inspection.layout.Layout.describe` names the values of a row when debugging. Arrays that
travel together between the kernels (an event list's columns, the per-packet
tables, the track state, the measurements) are :class:`~typing.NamedTuple` s,
which numba passes and unpacks by field name like a plain tuple.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from evsort.inspection.layout import Layout

#: Parameter vector of the packet kernel (:func:`._table.track_packet`, read by :func:`._density.detect` too),
#: built once per configuration by the stage. ``handoff`` is 1 to hand samples off when their
#: fully-visible span ends, 0 to emit them when the track ends; ``exclude`` the distance from a
#: track's prediction within which no new object is seeded (when its extent is unknown); ``split``
#: is 1 to keep touching objects apart (see ``_density.detect``); ``span`` says which fully-visible
#: span ends the hand-off: 0 the ROI's, 1 the object's own extent; ``chord`` is 1 to measure the
#: centre as the silhouette's centroid from its chords along the motion (``_density.extent_centres``);
#: ``outline`` is 1 to share out a touching group's events by the tracks' outline ellipses, not only their
#: boxes (``_split.partition_touching``).
PARAMS = Layout(
    "tracker parameters",
    (
        "w",
        "h",
        "cell",
        "tscale",
        "bw",
        "block",
        "seedmin",
        "half",
        "merge",
        "radius",
        "minev",
        "maxit",
        "ext",
        "order",
        "q",
        "r",
        "gate",
        "conf",
        "coast",
        "minlife",
        "vx0",
        "vy0",
        "vstd",
        "margin",
        "handoff",
        "exclude",
        "split",
        "span",
        "objpx",
        "chord",
        "outline",
    ),
)
(
    PW,
    PH,
    PCELL,
    PTSCALE,
    PBW,
    PBLOCK,
    PSEEDMIN,
    PHALF,
    PMERGE,
    PRADIUS,
    PMINEV,
    PMAXIT,
    PEXT,
    PORDER,
    PQ,
    PR,
    PGATE,
    PCONF,
    PCOAST,
    PMINLIFE,
    PVX0,
    PVY0,
    PVSTD,
    PMARGIN,
    PHANDOFF,
    PEXCLUDE,
    PSPLIT,
    PSPAN,
    POBJPX,
    PCHORD,
    POUTLINE,
) = PARAMS.offsets()
PARAMS.verify(globals(), "P")
NPARAM = PARAMS.size


class EventColumns(NamedTuple):
    """An event list as the kernels read and write it: one contiguous array per column (a packet, the event log)."""

    x: np.ndarray  # uint16 column
    y: np.ndarray  # uint16 row
    t: np.ndarray  # int64 µs
    p: np.ndarray  # int8 polarity

    def describe(self, n: int | None = None) -> dict[str, list]:
        """The first ``n`` events (all by default) by column, for debugging."""
        return {f: getattr(self, f)[:n].tolist() for f in self._fields}


class PacketTables(NamedTuple):
    """The packet kernel's fixed inputs, built once per configuration and sensor (``MeanShiftTracker._prepare``)."""

    params: np.ndarray  # the PARAMS vector
    time_weights: np.ndarray  # _density.time_weight_table
    cell_of: np.ndarray  # _density.cell_table
    grid: np.ndarray  # density grid (_density.GROWS × cells), zero between packets
    touched: np.ndarray  # cells a packet touched

    def describe(self) -> dict[str, object]:
        """The parameters by name and the shapes of the tables, for debugging."""
        out: dict[str, object] = {"params": PARAMS.describe(self.params)}
        out.update({f: getattr(self, f).shape for f in self._fields[1:]})
        return out


class TrackTables(NamedTuple):
    """What the packet kernel updates in place: the track table, the id counters and the report of the packet."""

    table: np.ndarray  # slots × _table.TRACK rows
    ids: np.ndarray  # int64 [next uid, next object id, measurements dropped because the table was full]
    ended: np.ndarray  # slots × _table.EVENT rows: what happened to tracks during the packet


class Measurements(NamedTuple):
    """One packet's measurements: centres ``(m, 2)``, mean ages (µs before the packet end) ``(m,)``, half sides
    of the extents ``(m, 2)`` (0 for centroid measurements)."""

    centres: np.ndarray
    ages: np.ndarray
    halves: np.ndarray

    def describe(self) -> list[dict[str, float]]:
        """One dict per measurement, for debugging."""
        return [
            {"x": float(c[0]), "y": float(c[1]), "age_us": float(a), "half_x": float(h[0]), "half_y": float(h[1])}
            for c, a, h in zip(self.centres, self.ages, self.halves)
        ]


class PixelBox(NamedTuple):
    """A box of whole pixels, bounds included."""

    x0: int
    x1: int
    y0: int
    y1: int
