"""The infoNode: the compiled scanner's fast path gives exactly what ``xml.etree`` gives, or declines."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from evsort.inspection.io.aedat4.fastpath._info import (
    StreamDecl,
    _parsed,
    _scanned,
    build_info,
    parse_info,
    streams_from_rows,
)

DECLS = [
    StreamDecl(0, "EVTS", "events", 346, 260, "DAVIS346_00000002", 1589163005536052, "LZ4"),
    StreamDecl(1, "FRME", "frames", 346, 260, "DAVIS346_00000002", 1589163005536052, "LZ4"),
    StreamDecl(2, "IMUS", "imu", None, None, "DAVIS346_00000002", 1589163005536052, "LZ4"),
    StreamDecl(3, "TRIG", "triggers", None, None, None, None, "ZSTD"),
]
DV_XML = build_info(DECLS, module="capture").encode()


def _outcome(fn, xml: bytes):
    try:
        return fn(xml)
    except ValueError as e:
        return ("error", str(e))


def _by_etree(xml: bytes):
    return streams_from_rows(_parsed(xml.rstrip(b"\0")))


def _same_as_etree(xml: bytes) -> bool:
    """parse_info equals the xml.etree path; returns whether the scanner took the document."""
    assert _outcome(parse_info, xml) == _outcome(_by_etree, xml)
    try:
        return _scanned(xml.rstrip(b"\0")) is not None
    except ValueError:
        return True


def test_dv_layout_goes_through_the_scanner():
    assert _same_as_etree(DV_XML)
    assert parse_info(DV_XML) == DECLS
    assert _same_as_etree(DV_XML + b"\0\0\0")


@pytest.mark.parametrize(
    "name", ["davis346_trimmed_eventvisionlib_sample.aedat4", "dvxplorer_320x240_tonic_sample.aedat4"]
)
def test_real_headers_go_through_the_scanner(real, name):
    from evsort.inspection.io.aedat4._schema import decode_header

    raw = real(f"aedat4/{name}").read_bytes()
    n = int.from_bytes(raw[14:18], "little")
    xml = decode_header(raw[18 : 18 + n])[2]
    assert _same_as_etree(xml)
    assert parse_info(xml)[0].type == "EVTS"


@pytest.mark.parametrize(
    "xml, taken",
    [
        # what the scanner declines: the fallback answers
        (DV_XML.replace(b"LZ4", b"L&amp;Z4", 1), False),
        (DV_XML.replace(b"DAVIS346_00000002", "DAVIS\u00e9".encode(), 1), False),
        (b'<?xml version="1.0"?>' + DV_XML, False),
        (DV_XML.replace(b"<attr", b"<!-- c --><attr", 1), False),
        (DV_XML.replace(b' type="string"', b'  type="string"', 1), False),
        (DV_XML.replace(b"</dv>", b"</dv><x/>"), False),
        (DV_XML.replace(b">DAVIS346_00000002<", b">DAVIS\r\n346<", 1), False),  # XML reads CR LF as LF
        (DV_XML.replace(b'path="/outInfo/0/"', b'path="/out\tInfo/"', 1), False),  # and a tab in a value as a space
        (DV_XML.replace(b"</dv>", b""), False),
        (DV_XML.replace(b"</node>", b"", 1), False),
        (DV_XML.replace(b"<dv", b"<vd").replace(b"</dv", b"</vd"), False),
        (DV_XML.replace(b'"compression"', b'"compression" type="x" x', 1), False),
        # what it takes, including the rules on which nodes count
        (
            b'<dv><node name="other"><node name="5">'
            b'<attr key="typeIdentifier" type="string">EVTS</attr></node></node></dv>',
            True,
        ),
        (DV_XML.replace(b'name="outInfo"', b'name="outInfo2"'), True),
        (
            DV_XML.replace(b"</dv>", b'<node name="outInfo"><node name="9"/></node></dv>').replace(
                b'<node name="9"/>', b'<node name="9"></node>'
            ),
            True,
        ),
        (
            DV_XML.replace(
                b'<node name="info"',
                b'<node name="info"><attr key="sizeX" type="int">1</attr></node><node name="info"',
                1,
            ),
            True,
        ),
        (
            DV_XML.replace(
                b'<attr key="sizeX" type="int">346</attr>',
                b'<attr key="sizeX" type="int">346</attr><attr key="sizeX" type="int">12</attr>',
                1,
            ),
            True,
        ),
        (
            DV_XML.replace(
                b'<node name="info"',
                b'<node name="deep"><node name="info"><attr key="sizeY" type="int">7</attr></node></node>'
                b'<node name="info"',
                1,
            ),
            True,
        ),
        (DV_XML.replace(b'name="1"', b'name="0"', 1), True),
        # keys where they do not count: an info key on the stream node, a stream key in its info node
        (DV_XML.replace(b">IMUS</attr>", b'>IMUS</attr><attr key="sizeX" type="int">9</attr>', 1), True),
        (
            DV_XML.replace(
                b'<attr key="sizeX"', b'<attr key="typeIdentifier" type="string">FRME</attr><attr key="sizeX"', 1
            ),
            True,
        ),
        (DV_XML.replace(b'name="1"', b'name="x"', 1), True),
        (DV_XML.replace(b'name="1"', b'name=""', 1), True),
        (DV_XML.replace(b">346<", b">3.5<", 1), True),
        (b'<dv><node name="outInfo"></node></dv>', True),
        (b"<dv></dv>", True),
        (b'<dv version="2.0">\n\t<node name="outInfo" path="/x/" >\r\n</node ></dv >\n', True),
    ],
)
def test_scanner_takes_only_what_it_reproduces(xml, taken):
    assert _same_as_etree(xml) == taken


_PIECES = [
    b"<",
    b">",
    b"/",
    b'"',
    b"&",
    b" ",
    b"\n",
    b"\r",
    b"\t",
    b"\0",
    b"\x01",
    b"\xc3\xa9",
    b"node",
    b"attr",
    b"dv",
    b'name="',
    b'key="',
    b'type="',
    b"outInfo",
    b"info",
    b"sizeX",
    b"7",
    b"</node>",
    b"</attr>",
    b"\r\n",
    b'<attr key="sizeX" type="int">5</attr>',
    b'<attr key="typeIdentifier" type="string">IMUS</attr>',
    b'<node name="info">',
    b'<node name="4">',
]


@settings(max_examples=600, deadline=None, derandomize=True)
@given(st.data())
def test_mutated_documents_give_what_etree_gives(data):
    xml = bytearray(DV_XML)
    for _ in range(data.draw(st.integers(1, 4), label="edits")):
        at = data.draw(st.integers(0, len(xml)), label="at")
        kind = data.draw(st.sampled_from(["insert", "delete", "replace"]), label="kind")
        piece = data.draw(st.sampled_from(_PIECES), label="piece")
        if kind == "insert":
            xml[at:at] = piece
        elif kind == "delete":
            del xml[at : at + data.draw(st.integers(1, 40), label="length")]
        else:
            xml[at : at + len(piece)] = piece
    _same_as_etree(bytes(xml))


@settings(max_examples=300, deadline=None, derandomize=True)
@given(st.lists(st.sampled_from(_PIECES), max_size=60).map(b"".join))
def test_random_documents_give_what_etree_gives(body):
    _same_as_etree(b'<dv><node name="outInfo">' + body + b"</node></dv>")
