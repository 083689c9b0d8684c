"""Fuzzing the readers: truncated, bit-flipped and random files raise only evsort's own errors.

Corpus: every real sample in ``../shared/data/real`` that a registered reader
claims, plus a small file per writable format written here. Each example cuts
a file (at most its first 64 KiB, to stay fast) at a random length and flips
random bits, then streams the result to the end — through format detection, and
straight through every reader class on random bytes. Allowed outcomes: the
events, or an :class:`~evsort.inspection.errors.EvsortError`. Anything else
(IndexError, struct.error, ValueError, a numba error, a crash) fails, and so
does a stream that takes longer than :data:`DEADLINE_S` (a hang).

The default run stays well under a minute; ``-m slow`` runs many more examples.
"""

from __future__ import annotations

import atexit
import shutil
import tempfile
import threading
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from evsort.inspection.errors import EvsortError
from evsort.inspection.io import READERS, open_recording

REAL = Path(__file__).resolve().parents[3].parent / "shared" / "data" / "real"
PREFIX_BYTES = 64 * 1024
#: Files up to this size are also fuzzed whole (bit flips near the start and the end).
WHOLE_FILE_BYTES = 1 << 20
DEADLINE_S = 20.0

FAST = settings(
    max_examples=30,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    derandomize=True,
)
SLOW = settings(
    max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large]
)


def _claimed(path: Path) -> bool:
    name = path.name.lower()
    return any(name.endswith(ext) for cls in READERS.values() for ext in cls.extensions)


def _real_corpus() -> list[Path]:
    if not REAL.is_dir():
        return []
    return [
        p
        for p in sorted(REAL.rglob("*"))
        if p.is_file() and not p.name.endswith((".md", "_calib.txt", "_labels.csv")) and _claimed(p)
    ]


_SYNTH_DIR = Path(tempfile.mkdtemp(prefix="evsort-fuzz-"))
atexit.register(shutil.rmtree, _SYNTH_DIR, True)


def _synthetic_corpus() -> list[Path]:
    """A few thousand events per format evsort can write or encode, written once per session."""
    from evsort.inspection.synthetic_recording import (
        producible_formats,
        write_synthetic_any,
    )

    out = []
    for fmt, ext in sorted(producible_formats().items()):
        path = _SYNTH_DIR / f"small_{fmt}{ext}"
        try:
            write_synthetic_any(path, 3000, fmt, width=128, height=96, seed=4, chunk_events=1000)
        except EvsortError:
            continue
        out.append(path)
    return out


CORPUS = _real_corpus() + _synthetic_corpus()
IDS = [p.relative_to(REAL).as_posix() if p.is_relative_to(REAL) else p.name for p in CORPUS]


def _stream(path: Path, repair: bool, fmt: str | None = None) -> int:
    """Read ``path`` to the end; return the event count."""
    n = 0
    reader = open_recording(path, fmt, repair=repair)
    try:
        for chunk in reader.chunks():
            n += len(chunk.events)
    finally:
        reader.close()
    return n


def _stream_with_deadline(path: Path, repair: bool, fmt: str | None = None, what: str = "") -> None:
    """Stream in a worker thread; fail on any non-evsort exception or when it outlasts the deadline."""
    box: dict = {}

    def work():
        try:
            box["n"] = _stream(path, repair, fmt)
        except EvsortError as e:
            box["evsort"] = e
        except BaseException as e:  # noqa: BLE001 - the point of the test
            box["other"] = e

    th = threading.Thread(target=work, daemon=True)
    th.start()
    th.join(DEADLINE_S)
    if th.is_alive():
        pytest.fail(f"reading {what} did not finish within {DEADLINE_S} s (hang?)")
    if "other" in box:
        e = box["other"]
        raise AssertionError(f"reading {what} raised {type(e).__name__}: {e}") from e
    if "evsort" in box:
        msg = str(box["evsort"])
        assert "\n" not in msg.strip(), f"error message is not one line: {msg!r}"


def _mutate(data: bytes, cut: int, flips: list[tuple[int, int]]) -> bytes:
    buf = bytearray(data[:cut])
    for pos, bit in flips:
        if buf:
            buf[pos % len(buf)] ^= 1 << bit
    return bytes(buf)


def _write_like(src: Path, data: bytes, folder: str) -> Path:
    # keep the name: formats without magic bytes are told apart by extension
    out = Path(folder) / src.name
    out.write_bytes(data)
    return out


flips = st.lists(st.tuples(st.integers(0, 1 << 30), st.integers(0, 7)), max_size=16)


def _prefix_case(src: Path, data: st.DataObject):
    head = src.read_bytes()[:PREFIX_BYTES]
    cut = data.draw(st.integers(0, len(head)), label="cut")
    fl = data.draw(flips, label="flips")
    repair = data.draw(st.booleans(), label="repair")
    with tempfile.TemporaryDirectory() as d:
        p = _write_like(src, _mutate(head, cut, fl), d)
        _stream_with_deadline(p, repair, what=f"{src.name} cut at {cut} with flips {fl} (repair={repair})")


def _whole_case(src: Path, data: st.DataObject):
    whole = src.read_bytes()
    fl = data.draw(flips, label="flips")
    # flip near the start (headers) or near the end (footers, indexes)
    near_end = data.draw(st.booleans(), label="near_end")
    window = min(len(whole), PREFIX_BYTES)
    base = len(whole) - window if near_end else 0
    fl = [(base + pos % max(window, 1), bit) for pos, bit in fl]
    repair = data.draw(st.booleans(), label="repair")
    with tempfile.TemporaryDirectory() as d:
        p = _write_like(src, _mutate(whole, len(whole), fl), d)
        _stream_with_deadline(p, repair, what=f"{src.name} with flips {fl} (repair={repair})")


@pytest.mark.parametrize("src", CORPUS, ids=IDS)
@FAST
@given(data=st.data())
def test_truncated_and_flipped_prefix(src, data):
    _prefix_case(src, data)


WHOLE = [p for p in CORPUS if p.stat().st_size <= WHOLE_FILE_BYTES]


@pytest.mark.parametrize("src", WHOLE, ids=[IDS[CORPUS.index(p)] for p in WHOLE])
@FAST
@given(data=st.data())
def test_flipped_whole_file(src, data):
    _whole_case(src, data)


@pytest.mark.parametrize("fmt", sorted(READERS))
@FAST
@given(blob=st.binary(min_size=0, max_size=4096), repair=st.booleans())
def test_every_reader_on_random_bytes(fmt, blob, repair):
    """Each reader class, forced onto bytes it did not write: events or an evsort error."""
    ext = READERS[fmt].extensions[0] if READERS[fmt].extensions else ".bin"
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / f"random{ext}"
        p.write_bytes(blob)
        _stream_with_deadline(p, repair, fmt, what=f"{len(blob)} random bytes as {fmt}: {blob[:64]!r}...")


@pytest.mark.parametrize("fmt", sorted(READERS))
def test_every_reader_on_empty_and_tiny_files(fmt, tmp_path):
    ext = READERS[fmt].extensions[0] if READERS[fmt].extensions else ".bin"
    for blob in (b"", b"\x00", b"\xff" * 7, b"%", b"#\n", b"\n\n\n"):
        p = tmp_path / f"tiny{ext}"
        p.write_bytes(blob)
        _stream_with_deadline(p, False, fmt, what=f"{blob!r} as {fmt}")


@pytest.mark.slow
@pytest.mark.parametrize("src", CORPUS, ids=IDS)
@SLOW
@given(data=st.data())
def test_truncated_and_flipped_prefix_long(src, data):
    _prefix_case(src, data)


@pytest.mark.slow
@pytest.mark.parametrize("src", WHOLE, ids=[IDS[CORPUS.index(p)] for p in WHOLE])
@SLOW
@given(data=st.data())
def test_flipped_whole_file_long(src, data):
    _whole_case(src, data)


@pytest.mark.slow
@pytest.mark.parametrize("fmt", sorted(READERS))
@SLOW
@given(blob=st.binary(min_size=0, max_size=65536), repair=st.booleans())
def test_every_reader_on_random_bytes_long(fmt, blob, repair):
    ext = READERS[fmt].extensions[0] if READERS[fmt].extensions else ".bin"
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / f"random{ext}"
        p.write_bytes(blob)
        _stream_with_deadline(p, repair, fmt, what=f"{len(blob)} random bytes as {fmt}: {blob[:64]!r}...")


# Crashes the fuzzer found in readers, kept as exact reproducers. While a reader is not fixed
# its entry carries xfail(strict=True, reason=...); once fixed the mark goes and the case stays.
KNOWN_CRASHES = [
    # rosbag2: a damaged sqlite page gave a messages row whose id is None -> TypeError (fixed)
    pytest.param("rosbag/ros2_evt3_1280x720_trigger_0.db3", None, [(3583, 0)], id="rosbag2-null-message-id"),
    # aedat2: a partial record after a cut header gave a reshape ValueError (fixed)
    pytest.param("aedat2/davis240c_IMU_translBoxes.aedat", 243, [(70645 % 243, 0)], id="aedat2-partial-record"),
]


@pytest.mark.parametrize("rel, cut, flip_bits", KNOWN_CRASHES)
def test_known_crash_reproducers(real, tmp_path, rel, cut, flip_bits):
    src = real(rel)
    data = bytearray(src.read_bytes()[:cut])
    for pos, bit in flip_bits:
        data[pos] ^= 1 << bit
    p = tmp_path / src.name
    p.write_bytes(bytes(data))
    _stream_with_deadline(p, False, what=f"{rel} cut at {cut} with bits {flip_bits} flipped")
