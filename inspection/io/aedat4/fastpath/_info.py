"""The infoNode: the XML stream description inside the AEDAT 4.0 header.

``<dv><node name="outInfo">`` holds one ``<node name="ID">`` per stream with
attributes ``typeIdentifier`` (EVTS, FRME, IMUS, TRIG, ...), ``originalOutputName``
(the stream name dv-processing uses: events, frames, imu, triggers),
``compression``, and an ``<node name="info">`` child with ``sizeX``/``sizeY``
(events and frames), ``source`` (camera name and serial) and ``tsOffset``.
"""

from __future__ import annotations

from xml.sax.saxutils import escape, quoteattr

import numpy as np

from ....aedat4_plain import (  # noqa: F401  (the numba-free parts, re-exported)
    KNOWN_TYPES,
    StreamDecl,
    streams_from_rows,
)
from ....aedat4_plain import info_rows_by_etree as _parsed
from . import _info_scan as scan

_DESCRIPTIONS = {
    "EVTS": "Array of events (polarity ON/OFF).",
    "FRME": "Standard frame (8-bit image).",
    "IMUS": "Inertial Measurement Unit data samples.",
    "TRIG": "External triggers and special signals.",
}


def parse_info(xml: bytes) -> list[StreamDecl]:
    """Streams declared by an infoNode; ValueError says what is wrong with it.

    The layout DV writes goes through a compiled scanner (:mod:`._info_scan`);
    anything else, and every malformed document, through ``xml.etree``.
    """
    xml = xml.rstrip(b"\0")
    found = _scanned(xml)
    return streams_from_rows(found if found is not None else _parsed(xml))


# Both ways give, per stream node, its name and the values of _info_scan.KEYS (None: absent).
def _scanned(xml: bytes) -> list[list[str | None]] | None:
    """Per stream node by the scanner, or None when it declines."""
    out = np.empty((scan.MAX_STREAMS, scan.COLUMNS), np.int64)
    n = int(scan.scan_info(np.frombuffer(xml, np.uint8), out))
    if n == scan.NOT_MINE:
        return None
    if n == scan.NO_OUTINFO:
        raise ValueError("stream description has no outInfo node")
    return scanned_rows(xml.decode("ascii"), out, n)  # the scanner accepts ASCII only


def scanned_rows(text: str, out: np.ndarray, n: int) -> list[list[str | None]]:
    """Per stream node, the texts of the spans :func:`._info_scan.scan_info` put in ``out``."""
    return [[text[a:b] if a >= 0 else None for a, b in zip(row[::2], row[1::2])] for row in out[:n].tolist()]


def build_info(streams: list[StreamDecl], module: str = "evsort") -> str:
    """The infoNode XML for ``streams`` (the layout dv-processing's writer produces)."""
    lines = ['<dv version="2.0">', '    <node name="outInfo" path="/outInfo/">']

    def attr(indent: int, key: str, kind: str, value) -> None:
        lines.append(f'{" " * indent}<attr key="{key}" type="{kind}">{escape(str(value))}</attr>')

    for s in streams:
        path = f"/outInfo/{s.id}/"
        lines.append(f'        <node name="{s.id}" path={quoteattr(path)}>')
        attr(12, "compression", "string", s.compression or "LZ4")
        attr(12, "originalModuleName", "string", module)
        attr(12, "originalOutputName", "string", s.name)
        attr(12, "typeDescription", "string", _DESCRIPTIONS.get(s.type, "Custom data type output."))
        attr(12, "typeIdentifier", "string", s.type)
        lines.append(f'            <node name="info" path={quoteattr(path + "info/")}>')
        if s.width is not None and s.height is not None:
            attr(16, "sizeX", "int", s.width)
            attr(16, "sizeY", "int", s.height)
        if s.source:
            attr(16, "source", "string", s.source)
        if s.ts_offset is not None:
            attr(16, "tsOffset", "long", s.ts_offset)
        lines.append("            </node>")
        lines.append("        </node>")
    lines += ["    </node>", "</dv>", ""]
    return "\n".join(lines)
