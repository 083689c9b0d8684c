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
from dataclasses import dataclass, field
from pathlib import Path

from evsort.inspection.errors import FormatError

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
#: Bytes a header line may hold (deleted by ``bytes.translate`` to test a line in C).
_TEXT_BYTES = bytes([9, 13]) + bytes(range(0x20, 0x7F)) + bytes(range(0xA0, 0x100))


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
    whole_file: bytes | None = field(default=None, repr=False, compare=False)
    #: size of the file in bytes, as :func:`read_header` found it
    file_size: int = field(default=0, repr=False, compare=False)

    def get(self, key: str, default: str | None = None) -> str | None:
        """Value of ``key``, compared without regard to case."""
        if len(self._lower) != len(self.fields):  # fields edited after parsing
            self._lower = {k.lower(): v for k, v in self.fields.items()}
        return self._lower.get(key.lower(), default)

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
        out: dict = {}
        for key, name in (
            ("serial_number", "serial"),
            ("plugin_name", "plugin"),
            ("Date", "date"),
            ("integrator_name", "integrator"),
            ("firmware_version", "firmware"),
            ("system_ID", "system_id"),
            ("camera_integrator_name", "integrator"),
            ("generation", "sensor_generation"),
            ("sensor_generation", "sensor_generation"),
            ("sensor_name", "sensor"),
        ):
            v = self.get(key)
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
    # Find where the header ends (first line that is not '%' text, or '% end'),
    # then split the text once.
    pos = 0
    count = 0
    find, startswith = data.find, data.startswith
    while startswith(b"%", pos) and count < MAX_HEADER_LINES:
        end = find(b"\n", pos, pos + MAX_HEADER_LINE)
        if end < 0:
            break  # cut off by the end of ``data``
        body = data[pos + 1 : end]
        if body.translate(None, _TEXT_BYTES):
            break  # not text: binary data that happens to start with '%'
        pos = end + 1
        count += 1
        if body.strip().lower() == b"end":
            break
    hdr = PropheseeHeader(length=pos)
    for line in data[:pos].decode("latin-1").split("\n"):
        text = line[1:].strip()
        if not line or text.lower() == "end":
            continue
        hdr.lines.append(text)
        parts = text.split(None, 1)
        if parts:
            value = parts[1].strip() if len(parts) > 1 else ""
            hdr.fields[parts[0]] = value
            hdr._lower[parts[0].lower()] = value
    return hdr


def read_header(path: Path, *, kind: str) -> PropheseeHeader:
    """Read and check the header of the file at ``path``.

    Parameters
    ----------
    path : Path
        The recording.
    kind : str
        ``"RAW"`` or ``"DAT"``, used in error messages.

    Raises
    ------
    FormatError
        The file is empty, has no ``%`` header, or its header is cut off.
    """
    try:
        with open(path, "rb") as f:
            # 64 KiB: whole small files in one read (kept in ``whole_file``), and
            # any ordinary header.
            head = f.read(WHOLE_FILE_BYTES)
            size = os.fstat(f.fileno()).st_size
    except OSError as e:
        raise FormatError(path, f"cannot open: {e.strerror}") from None
    if not head:
        raise FormatError(path, "file is empty", offset=0)
    hdr = parse_header(head)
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
