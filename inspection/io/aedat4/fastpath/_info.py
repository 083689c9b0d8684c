"""The infoNode: the XML stream description inside the AEDAT 4.0 header.

``<dv><node name="outInfo">`` holds one ``<node name="ID">`` per stream with
attributes ``typeIdentifier`` (EVTS, FRME, IMUS, TRIG, ...), ``originalOutputName``
(the stream name dv-processing uses: events, frames, imu, triggers),
``compression``, and an ``<node name="info">`` child with ``sizeX``/``sizeY``
(events and frames), ``source`` (camera name and serial) and ``tsOffset``.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from xml.sax.saxutils import escape, quoteattr

import numpy as np

from . import _info_scan as scan

#: typeIdentifier -> evsort stream name and dv's default output name
KNOWN_TYPES = {"EVTS": "events", "FRME": "frames", "IMUS": "imu", "TRIG": "triggers"}
_DESCRIPTIONS = {
    "EVTS": "Array of events (polarity ON/OFF).",
    "FRME": "Standard frame (8-bit image).",
    "IMUS": "Inertial Measurement Unit data samples.",
    "TRIG": "External triggers and special signals.",
}


@dataclass(slots=True)
class StreamDecl:
    """One stream as the infoNode declares it."""

    id: int
    type: str
    name: str
    width: int | None = None
    height: int | None = None
    source: str | None = None
    ts_offset: int | None = None
    compression: str | None = None

    def as_dict(self) -> dict:
        d = {"id": self.id, "type": self.type, "name": self.name}
        for key, v in (("width", self.width), ("height", self.height), ("source", self.source),
                       ("ts_offset", self.ts_offset), ("compression", self.compression)):
            if v is not None:
                d[key] = v
        return d


def _attrs(node) -> dict[str, str]:
    return {a.get("key"): (a.text or "") for a in node.findall("attr") if a.get("key") is not None}


def _int(text: str | None, sid, key: str) -> int | None:
    """``text`` as an integer (None when absent or empty); ``key`` of stream ``sid`` names it in the error."""
    if not text:
        return None
    try:
        return int(text)
    except ValueError:
        what = "stream id" if sid is None else f"stream {sid} {key}"
        raise ValueError(f"{what} is {text!r}, not an integer") from None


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


def _parsed(xml: bytes) -> list[list[str | None]]:
    """Per stream node, by ``xml.etree``."""
    try:
        dv = ET.fromstring(xml)
    except ET.ParseError as e:
        raise ValueError(f"stream description is not valid XML ({e})") from None
    if dv.tag != "dv":
        raise ValueError(f"stream description's root element is <{dv.tag}>, expected <dv>")
    out = next((n for n in dv.findall("node") if n.get("name") == "outInfo"), None)
    if out is None:
        raise ValueError("stream description has no outInfo node")
    found = []
    for node in out.findall("node"):
        info_node = next((n for n in node.findall("node") if n.get("name") == "info"), None)
        a, info = _attrs(node), _attrs(info_node) if info_node is not None else {}
        found.append([node.get("name")] + [a.get(k) for k in scan.KEYS[: scan.STREAM_KEYS]]
                     + [info.get(k) for k in scan.KEYS[scan.STREAM_KEYS :]])
    return found


def streams_from_rows(found: list[list[str | None]]) -> list[StreamDecl]:
    """The declarations of per-stream rows (of the scanner or of ``xml.etree``); ValueError when they are wrong."""
    streams: list[StreamDecl] = []
    ids: set[int] = set()
    for name, compression, out_name, kind, size_x, size_y, source, ts_offset in found:
        sid = _int(name, None, "id")
        if sid is None:
            raise ValueError("a stream node has no id")
        if sid in ids:
            raise ValueError(f"stream id {sid} is declared twice")
        ids.add(sid)
        kind = kind or ""
        streams.append(
            StreamDecl(
                sid,
                kind,
                out_name or KNOWN_TYPES.get(kind, kind.lower() or f"stream{sid}"),
                _int(size_x, sid, "sizeX"),
                _int(size_y, sid, "sizeY"),
                source or None,
                _int(ts_offset, sid, "tsOffset"),
                compression or None,
            )
        )
    if not streams:
        raise ValueError("stream description declares no streams")
    return streams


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
