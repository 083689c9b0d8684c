"""The ``%`` header parser against the rule written out line by line."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from evsort.inspection.io._prophesee_header import (
    MAX_HEADER_LINE,
    MAX_HEADER_LINES,
    parse_header,
    sniffed_header,
)

_TEXT = bytes([9, 13]) + bytes(range(0x20, 0x7F)) + bytes(range(0xA0, 0x100))


def _reference_length(data: bytes) -> int:
    """Where the header ends: '%' lines of text bytes, each under MAX_HEADER_LINE, up to a '% end' line."""
    pos = count = 0
    while data.startswith(b"%", pos) and count < MAX_HEADER_LINES:
        end = data.find(b"\n", pos, pos + MAX_HEADER_LINE)
        if end < 0:
            break
        body = data[pos + 1 : end]
        if body.translate(None, _TEXT):
            break
        pos = end + 1
        count += 1
        if body.strip().lower() == b"end":
            break
    return pos


def _reference_fields(head: bytes) -> tuple[list[str], dict[str, str]]:
    lines, fields = [], {}
    for line in head.decode("latin-1").split("\n"):
        text = line[1:].strip()
        if not line or text.lower() == "end":
            continue
        lines.append(text)
        parts = text.split(None, 1)
        if parts:
            fields[parts[0]] = parts[1].strip() if len(parts) > 1 else ""
    return lines, fields


def _check(data: bytes) -> None:
    hdr = parse_header(data)
    if not data.startswith(b"%"):
        assert hdr is None
        return
    n = _reference_length(data)
    assert hdr.length == n
    assert (hdr.lines, hdr.fields) == _reference_fields(data[:n])
    assert all(hdr.get(k.upper()) == hdr.get(k) for k in hdr.fields)


def test_known_header():
    data = b"% Date 2020-09-14 14:18:29\n% evt 3.0\n%  serial_number  00001034 \n%\n% end\n%geometry 9x9\n\x00\x25"
    hdr = parse_header(data)
    assert hdr.length == data.index(b"%geometry")
    assert hdr.lines == ["Date 2020-09-14 14:18:29", "evt 3.0", "serial_number  00001034", ""]
    assert hdr.fields == {"Date": "2020-09-14 14:18:29", "evt": "3.0", "serial_number": "00001034"}
    assert hdr.evt_version() == "3.0"


def test_binary_byte_ends_the_header():
    data = b"% evt 2.0\n% a\x01b\n% c d\n"
    assert parse_header(data).length == len(b"% evt 2.0\n")


def test_line_limits():
    long_ok = b"%" + b"x" * (MAX_HEADER_LINE - 2) + b"\n"
    too_long = b"%" + b"x" * (MAX_HEADER_LINE - 1) + b"\n"
    assert parse_header(long_ok + b"% a b\n").length == len(long_ok) + 6
    assert parse_header(too_long + b"% a b\n").length == 0
    many = b"% k v\n" * MAX_HEADER_LINES
    assert parse_header(many + b"% k w\n").length == len(many)
    # the end line past the limit is not part of the header either
    assert parse_header(many + b"% end\n").length == len(many)
    assert parse_header(many[:-6] + b"% END \r\n").length == len(many) + 2


_pieces = st.sampled_from(
    [
        b"%",
        b"% ",
        b"end",
        b"END",
        b" ",
        b"\t",
        b"\r",
        b"\n",
        b"\xa0",
        b"\x85",
        b"\x00",
        b"evt 3.0",
        b"format EVT3;width=1280;height=720",
        b"k",
        b"v",
        b"x" * 300,
    ]
)


@settings(max_examples=400, deadline=None, derandomize=True)
@given(st.lists(_pieces, max_size=40).map(b"".join))
def test_matches_the_rule(data):
    _check(data)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.binary(max_size=200))
def test_matches_the_rule_on_any_bytes(data):
    _check(b"%" + data)


def test_sniffed_header_parses_each_head_once():
    a = b"% evt 3.0\n" + b"\x00" * 8
    b = bytes(bytearray(a))  # equal content, another object
    first = sniffed_header(a)
    assert sniffed_header(a) is first
    assert sniffed_header(b) is not first
    assert sniffed_header(b).fields == first.fields
