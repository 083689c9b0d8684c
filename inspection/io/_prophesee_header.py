"""The ``% key value`` ASCII header of Prophesee RAW (EVT 2.0/3.0) and DAT files.

Both formats open with text lines that start with ``%`` and end with ``\\n``;
binary data follows the last such line (newer RAW files end the header with a
``% end`` line). Keys seen in the wild:

- RAW: ``evt 2.0`` / ``evt 3.0`` (older files) or ``format EVT3;height=720;width=1280``
  (newer ones), ``geometry 1280x720``, ``plugin_name hal_plugin_gen41_evk3``,
  ``serial_number``, ``system_ID``, ``integrator_name``, ``firmware_version``, ``Date``.
- DAT: ``Data file containing N9Chronocam7Event2dE events.``, ``Version 2``,
  ``Date``, optionally ``Width``/``Height``.

Binary data may itself begin with the byte ``%`` (0x25), so a line only counts
as header when it is printable text of bounded length; the first line that is
not ends the header.

Older RAW files carry no geometry at all; the sensor size then follows from the
HAL plugin that recorded them (the table OpenEB keeps for RAW files without
geometry) or, failing that, from the sensor family named in the plugin.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field, replace
from pathlib import Path

from ..errors import FormatError

#: Longest line accepted as header text (real headers have lines of < 200 bytes).
MAX_HEADER_LINE = 4096
#: Files up to this size are read whole by :func:`read_header`.
WHOLE_FILE_BYTES = 1 << 16
#: Most header lines accepted before the header is declared corrupt.
MAX_HEADER_LINES = 4096

#: Sensor size of the HAL plugins that wrote RAW files without a geometry line.
PLUGIN_GEOMETRY: dict[str, tuple[int, int]] = {
    "hal_plugin_gen3_fx3": (640, 480),
    "hal_plugin_gen31_fx3": (640, 480),
    "hal_plugin_gen31_evk2": (640, 480),
    "hal_plugin_gen31_evk3": (640, 480),
    "hal_plugin_gen4_fx3": (1280, 720),
    "hal_plugin_gen4_evk2": (1280, 720),
    "hal_plugin_gen41_evk2": (1280, 720),
    "hal_plugin_gen41_evk3": (1280, 720),
}

#: Sensor families by the name fragment a plugin or sensor line carries.
FAMILY_GEOMETRY: tuple[tuple[str, tuple[int, int]], ...] = (
    ("imx636", (1280, 720)),
    ("imx646", (1280, 720)),
    ("genx320", (320, 320)),
    ("saphir", (320, 320)),
    ("gen41", (1280, 720)),
    ("gen4", (1280, 720)),
    ("gen31", (640, 480)),
    ("gen3", (640, 480)),
)

_PRINTABLE = re.compile(rb"^%[\x20-\x7e\t\xa0-\xff]*\r?\n$")
#: Bytes a header line may hold.
_TEXT_CLASS = rb"[\t\r\x20-\x7e\xa0-\xff]"
_END_LINE = rb"%[ \t\r]*(?i:end)[ \t\r]*\n"
#: Header lines: '%', up to MAX_HEADER_LINE - 2 text bytes and '\n', at most
#: MAX_HEADER_LINES of them; a '% end' line (group 1) is the last one.
_HEADER_LINES = re.compile(
    rb"(?:%%(?!%s)%s{0,%d}\n){0,%d}((?=%%%s{0,%d}\n)%s)?"
    % (_END_LINE[1:], _TEXT_CLASS, MAX_HEADER_LINE - 2, MAX_HEADER_LINES, _TEXT_CLASS, MAX_HEADER_LINE - 2, _END_LINE)
)


#: header keys (lower case: keys compare without regard to case) -> metadata names, first found wins
_METADATA_KEYS = (
    ("serial_number", "serial"),
    ("plugin_name", "plugin"),
    ("date", "date"),
    ("integrator_name", "integrator"),
    ("firmware_version", "firmware"),
    ("system_id", "system_id"),
    ("camera_integrator_name", "integrator"),
    ("generation", "sensor_generation"),
    ("sensor_generation", "sensor_generation"),
    ("sensor_name", "sensor"),
)


@dataclass
class PropheseeHeader:
    """A parsed ``%`` header.

    Attributes
    ----------
    length : int
        Bytes the header occupies; binary data starts here.
    fields : dict
        ``key -> value`` per line (first word is the key; later lines win).
    lines : list of str
        The header lines without ``%`` and line end, in file order.
    """

    length: int
    fields: dict[str, str] = field(default_factory=dict)
    lines: list[str] = field(default_factory=list)
    _lower: dict[str, str] = field(default_factory=dict, repr=False, compare=False)
    #: the whole file, when :func:`read_header` read all of it (small files): saves a second read
    whole_file: bytes | bytearray | None = field(default=None, repr=False, compare=False)
    #: size of the file in bytes, as :func:`read_header` found it
    file_size: int = field(default=0, repr=False, compare=False)

    def _index(self) -> dict[str, str]:
        """The fields by lower-case key (made again when the fields were edited after parsing)."""
        if len(self._lower) != len(self.fields):
            self._lower = {k.lower(): v for k, v in self.fields.items()}
        return self._lower

    def get(self, key: str, default: str | None = None) -> str | None:
        """Value of ``key``, compared without regard to case."""
        return self._index().get(key.lower(), default)

    # RAW -------------------------------------------------------------------------
    def evt_version(self) -> str | None:
        """The RAW encoding the header names: ``"2.0"``, ``"2.1"``, ``"3.0"``, another string, or None."""
        fmt = self.get("format")
        if fmt is not None:
            name = fmt.split(";")[0].strip().upper()
            m = re.fullmatch(r"EVT ?(\d+(?:\.\d+)?)", name)
            if m:
                v = m.group(1)
                if "." not in v:
                    # EVT2 -> 2.0, EVT21 -> 2.1 (Metavision's names)
                    v = v + ".0" if len(v) == 1 else v[0] + "." + v[1:]
                return v
            return name
        evt = self.get("evt")
        if evt is not None:
            v = evt.strip()
            return v if "." in v else v + ".0"
        return None

    def sensor_size(self) -> tuple[int, int, str] | None:
        """``(width, height, source)`` from the header, or None when it names no size.

        ``source`` says where the size came from: ``"header"`` (a geometry,
        format or Width/Height line) or ``"plugin"`` (the recording plugin's
        known sensor).
        """
        fmt = self.get("format")
        if fmt is not None:
            opts = dict(
                part.strip().split("=", 1) for part in fmt.split(";")[1:] if "=" in part
            )
            w, h = _int(opts.get("width")), _int(opts.get("height"))
            if w and h:
                return w, h, "header"
        geom = self.get("geometry")
        if geom is not None:
            m = re.fullmatch(r"\s*(\d+)\s*x\s*(\d+)\s*", geom)
            if m and int(m.group(1)) > 0 and int(m.group(2)) > 0:
                return int(m.group(1)), int(m.group(2)), "header"
        w, h = _int(self.get("width")), _int(self.get("height"))
        if w and h:
            return w, h, "header"
        plugin = (self.get("plugin_name") or "").strip().lower()
        if plugin in PLUGIN_GEOMETRY:
            return (*PLUGIN_GEOMETRY[plugin], "plugin")
        names = " ".join(filter(None, [plugin, (self.get("sensor_name") or "").lower()]))
        for frag, size in FAMILY_GEOMETRY:
            if frag in names:
                return (*size, "plugin")
        return None

    def metadata(self) -> dict:
        """The header's descriptive fields under stable names (serial, plugin, date, ...)."""
        lower = self._index()
        out: dict = {}
        for key, name in _METADATA_KEYS:
            v = lower.get(key)
            if v is not None and name not in out:
                out[name] = v
        return out

    # DAT -------------------------------------------------------------------------
    def is_dat(self) -> bool:
        """Whether the header is a DAT one (``Data file containing ...`` or ``Version N``, no EVT line)."""
        if self.evt_version() is not None:
            return False
        if any(line.lower().startswith("data file containing") for line in self.lines):
            return True
        return self.get("Version") is not None

    def dat_event_class(self) -> str | None:
        """The C++ event class a DAT header names (``Event2d``, ``EventCD``, ...), if any."""
        for line in self.lines:
            m = re.match(r"data file containing\s+(\S+)", line, re.IGNORECASE)
            if m:
                mangled = m.group(1)
                # Itanium-mangled names such as N9Chronocam7Event2dE: take the last identifier.
                parts = re.findall(r"\d+([A-Za-z_]\w*?)(?=\d|E$|$)", mangled)
                return parts[-1] if parts else mangled
        return None


def _int(v) -> int | None:
    if v is None:
        return None
    try:
        n = int(str(v).strip())
    except (TypeError, ValueError):
        return None
    return n if n > 0 else None


def parse_header(data: bytes) -> PropheseeHeader | None:
    """Parse the header at the start of ``data`` (the file's first bytes).

    Returns None when ``data`` does not start with ``%``. A header line that is
    cut off by the end of ``data`` stops the header at the previous line; the
    caller decides whether that means truncation (see :func:`read_header`).
    """
    if not data.startswith(b"%"):
        return None
    # The header's lines in one C pass (see _HEADER_LINES), then split once.
    m = _HEADER_LINES.match(data)
    pos = m.end()
    if m.group(1) is not None and data.count(b"\n", 0, pos) > MAX_HEADER_LINES:
        pos = m.start(1)  # the '% end' line would be one line too many
    hdr = PropheseeHeader(length=pos)
    lines, fields, lower = hdr.lines, hdr.fields, hdr._lower
    for line in data[:pos].decode("latin-1").split("\n"):
        text = line[1:].strip()
        if not text:
            if line:
                lines.append(text)
            continue
        if len(text) == 3 and text.lower() == "end":
            continue
        lines.append(text)
        # split() eats the whitespace run after the key, and the text is stripped: no more strip
        parts = text.split(None, 1)
        key = parts[0]
        value = parts[1] if len(parts) == 2 else ""
        fields[key] = value
        lower[key.lower()] = value
    return hdr


#: The last head :func:`sniffed_header` parsed, and what it gave.
_sniffed: tuple[bytes | None, PropheseeHeader | None] = (None, None)


def sniffed_header(head: bytes) -> PropheseeHeader | None:
    """:func:`parse_header` of ``head`` for the readers' ``sniff`` methods (treat the result as read-only).

    Format detection hands one ``head`` object to every reader in turn, and the
    EVT 2.0, EVT 3.0 and DAT readers all need its header: it is parsed once per
    object (identity, not content, is compared, so nothing carries over from
    one detection to the next).
    """
    global _sniffed
    last, hdr = _sniffed
    if head is not last:
        hdr = parse_header(head)
        _sniffed = (head, hdr)
    return hdr


def read_header(path: Path, *, kind: str, head: bytes | None = None, size: int | None = None) -> PropheseeHeader:
    """Read and check the header of the file at ``path``.

    Parameters
    ----------
    path : Path
        The recording.
    kind : str
        ``"RAW"`` or ``"DAT"``, used in error messages.
    head, size : optional
        The file's first bytes as format detection read them, used instead of
        reading the file again when they hold at least :data:`WHOLE_FILE_BYTES`
        bytes or the whole file; the file's size (as the reader's ``stat`` found it).

    Raises
    ------
    FormatError
        The file is empty, has no ``%`` header, or its header is cut off.
    """
    if head is not None and size is not None and (len(head) >= WHOLE_FILE_BYTES or len(head) == size):
        head = head[:WHOLE_FILE_BYTES]
        hdr = sniffed_header(head)
        hdr = None if hdr is None else replace(hdr)  # the sniffed one stays as it was
    else:
        try:
            # unbuffered: one read; 64 KiB: whole small files in one read (kept in
            # ``whole_file``), and any ordinary header; into a bytearray: a small
            # file's words are then decoded in place (writable, no copy)
            with open(path, "rb", buffering=0) as f:
                head = bytearray(WHOLE_FILE_BYTES if size is None else min(size + 1, WHOLE_FILE_BYTES))
                del head[f.readinto(head) :]
                if size is None:
                    size = os.fstat(f.fileno()).st_size
        except OSError as e:
            raise FormatError(path, f"cannot open: {e.strerror}") from None
        hdr = parse_header(head)
    if not head:
        raise FormatError(path, "file is empty", offset=0)
    if hdr is None:
        raise FormatError(path, f"no Prophesee {kind} header (the file should start with '% ' text lines)", offset=0)
    if len(head) < size and hdr.length > len(head) - MAX_HEADER_LINE:
        # The header may go on past what we read: read up to the longest header accepted.
        with open(path, "rb") as f:
            data = f.read(MAX_HEADER_LINE * MAX_HEADER_LINES)
        hdr = parse_header(data)
        head = data
    rest = head[hdr.length : hdr.length + MAX_HEADER_LINE]
    at_eof = hdr.length + len(rest) >= size
    if rest.startswith(b"%") and b"\n" not in rest and at_eof and _PRINTABLE.match(rest + b"\n"):
        raise FormatError(path, f"truncated {kind} header: the last '%' line has no line end", offset=hdr.length)
    if not hdr.lines:
        raise FormatError(path, f"no Prophesee {kind} header (the file should start with '% ' text lines)", offset=0)
    if len(head) == size and hdr.length <= size:
        hdr.whole_file = head
    hdr.file_size = size
    return hdr
