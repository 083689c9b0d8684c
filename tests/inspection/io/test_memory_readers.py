"""Bounded memory for the formats evsort reads but does not write.

``test_memory.py`` covers every format evsort can write or encode, at the
readers' default chunk size. The formats here (DAT, AEDAT 2.0 and 3.1, N-MNIST
``.bin``, Event Stream, UZH/RPG text, Metavision HDF5, ROS 2 bags) are written by small
vectorised encoders below and read with a small chunk size, so that a file of
a few chunks and one ten times longer stay quick to make: the peak memory the
streaming allocates (tracemalloc: numpy and Python) must stay within 1.1× that
of the short file plus 256 KiB, and no chunk may outgrow the chunk size.
"""

from __future__ import annotations

import functools
import struct
import tracemalloc

import numpy as np
import pytest

from evsort.inspection.io import READERS

CHUNK = 50_000
#: a bit over two chunks; the long file has ten times as many events
SMALL = 2 * CHUNK + 20_000
W, H = 240, 180



def _events(n: int, seed: int):
    """``n`` events in time order (steps of 0-12 µs: below every format's wrap and overflow limits)."""
    rng = np.random.default_rng(seed)
    t = 1000 + np.cumsum(rng.integers(0, 13, n))
    return t.astype(np.int64), rng.integers(0, W, n), rng.integers(0, H, n), rng.integers(0, 2, n)


def _dat(path, t, x, y, on):
    rec = np.empty((len(t), 2), "<u4")
    rec[:, 0] = t
    rec[:, 1] = x | (y << 14) | (on << 28)
    header = f"% Data file containing EventCD events.\n% Version 2\n% Width {W}\n% Height {H}\n".encode()
    path.write_bytes(header + bytes([0x0C, 8]) + rec.tobytes())


def _aedat2(path, t, x, y, on):
    rec = np.empty((len(t), 2), ">u4")
    rec[:, 0] = (y << 22) | (x << 12) | (on << 11)  # DAVIS240C DVS addresses
    rec[:, 1] = t
    header = b"#!AER-DAT2.0\r\n# AEChip: eu.seebetter.ini.chips.davis.DAVIS240C\r\n#End Of ASCII Header\r\n"
    path.write_bytes(header + rec.tobytes())


def _aedat3(path, t, x, y, on, per_packet=4096):
    parts = [b"#!AER-DAT3.1\r\n#Format: RAW\r\n#Source 1: DAVIS240C\r\n#!END-HEADER\r\n"]
    ev = np.empty((len(t), 2), "<u4")
    ev[:, 0] = (x << 17) | (y << 2) | (on << 1) | 1
    ev[:, 1] = t
    for a in range(0, len(t), per_packet):
        body = ev[a : a + per_packet]
        n = len(body)
        parts.append(struct.pack("<hhiiiiii", 1, 1, 8, 4, 0, n, n, n) + body.tobytes())
    path.write_bytes(b"".join(parts))


def _atis_bin(path, t, x, y, on):
    t = t - t[0]
    rec = np.empty((len(t), 5), np.uint8)
    rec[:, 0], rec[:, 1] = x, y
    rec[:, 2] = (on << 7) | ((t >> 16) & 0x7F)
    rec[:, 3], rec[:, 4] = (t >> 8) & 0xFF, t & 0xFF
    path.write_bytes(rec.tobytes())


def _event_stream(path, t, x, y, on):
    dt = np.diff(t, prepend=t[0])  # all below 127 µs: no overflow bytes
    rec = np.empty(len(t), [("b", "u1"), ("x", "<u2"), ("y", "<u2")])
    rec["b"], rec["x"], rec["y"] = (dt << 1) | on, x, y
    path.write_bytes(b"Event Stream" + bytes((2, 0, 0, 1)) + struct.pack("<HH", W, H) + rec.tobytes())


def _text(path, t, x, y, on):
    lines = "\n".join(
        f"{ti / 1e6:.6f} {xi} {yi} {pi}" for ti, xi, yi, pi in zip(t.tolist(), x.tolist(), y.tolist(), on.tolist())
    )
    path.write_text(lines + "\n")


def _metavision_hdf5(path, t, x, y, on):
    h5py = pytest.importorskip("h5py")
    cd = np.zeros(
        len(t),
        {
            "names": ["x", "y", "p", "t"],
            "formats": ["<u2", "<u2", "<i2", "<i8"],
            "offsets": [0, 2, 4, 8],
            "itemsize": 16,
        },
    )
    cd["x"], cd["y"], cd["p"], cd["t"] = x, y, on, t
    with h5py.File(path, "w") as f:
        f.attrs["geometry"] = f"{W}x{H}"
        f.create_dataset(
            "CD/events", data=cd, chunks=(16384,), maxshape=(None,), compression="gzip", compression_opts=1
        )
        f.create_dataset("CD/indexes", data=np.zeros(2, [("id", "<u8"), ("ts", "<i8")]))


def _rosbag2(path, t, x, y, on, *, rosbag, per_message=2000):
    ev = np.empty((len(t), 2), "<u4")
    ev[:, 0] = (x << 17) | (y << 2) | (on << 1) | 1  # libcaer polarity events, time in µs after time_base
    ev[:, 1] = t
    rosbag.write(path, [rosbag.packet("libcaer", ev[a : a + per_message].tobytes(), W, H)
                        for a in range(0, len(t), per_message)])


# format -> (encoder, file name, the reader's chunk-size option)
FORMATS = {
    "dat": (_dat, "rec.dat", "chunk_events"),
    "aedat2": (_aedat2, "rec.aedat", "chunk_records"),
    "aedat3": (_aedat3, "rec.aedat", "chunk_events"),
    "atis-bin": (_atis_bin, "rec.bin", "chunk_events"),
    "event-stream": (_event_stream, "rec.es", "chunk_events"),
    "rpg-text": (_text, "rec.txt", "chunk_events"),
    "prophesee_hdf5": (_metavision_hdf5, "rec.hdf5", "chunk_events"),
    "rosbag2": (_rosbag2, "rec.db3", "chunk_events"),
}


def _stream(reader) -> tuple[int, int]:
    n = biggest = 0
    with reader:
        for chunk in reader.chunks():
            n += len(chunk.events)
            biggest = max(biggest, len(chunk.events))
    return n, biggest


def _traced_peak(open_reader) -> tuple[int, int, int]:
    tracemalloc.start()
    try:
        n, biggest = _stream(open_reader())
        return n, biggest, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


@pytest.mark.parametrize("fmt", list(FORMATS))
def test_traced_memory_does_not_grow_with_length(tmp_path, fmt, rosbag):
    assert fmt in READERS, f"no reader registered as {fmt!r}"
    encode, name, option = FORMATS[fmt]
    if encode is _rosbag2:
        encode = functools.partial(_rosbag2, rosbag=rosbag)
    paths = []
    for k, n in ((1, SMALL), (10, 10 * SMALL)):
        (tmp_path / f"x{k}").mkdir()
        path = tmp_path / f"x{k}" / name
        encode(path, *_events(n, seed=k))
        paths.append(path)

    def opener(path):
        return lambda: READERS[fmt](path, **{option: CHUNK})

    _stream(opener(paths[0])())  # kernels compiled and loaded before measuring
    n1, chunk1, peak1 = _traced_peak(opener(paths[0]))
    n10, chunk10, peak10 = _traced_peak(opener(paths[1]))
    assert (n1, n10) == (SMALL, 10 * SMALL)
    assert max(chunk1, chunk10) <= CHUNK * 1.1, "chunks must stay bounded"
    assert peak10 <= 1.1 * peak1 + (256 << 10), (
        f"{fmt}: peak {peak1 / 2**20:.2f} MiB for {SMALL:,} events, {peak10 / 2**20:.2f} MiB for 10×")
