"""NumPy .npy/.npz reader and the .npz writer."""

from __future__ import annotations

import json

import numpy as np
import pytest

from evsort.inspection.errors import FormatError
from evsort.inspection.events import Events, Frames, Imu, RecordingChunk, Triggers
from evsort.inspection.io import detect_format, open_recording, open_writer
from evsort.inspection.io.numpy_files import NpzWriter, NumpyReader


@pytest.mark.real_data
@pytest.mark.parametrize(
    "rel, n, size, layout",
    [
        ("npy/edat24_davis240c_pick_example_events.npy", 118558, (240, 180), "rows (xytp)"),
        ("npy/edat24_davis240c_screw_example_events.npy", 139212, (240, 180), "rows (xytp)"),
        ("npy/expelliarmus_decoded_evt3_sample.npy", 219596, (1280, 720), "structured"),
        ("npy/expelliarmus_decoded_pedestrians_cut_5000ev.npy", 5000, (1280, 699), "structured"),
        ("npy/expelliarmus_decoded_ncars_obj_004397.npy", 4407, (54, 61), "structured"),
    ],
)
def test_real_files(real, rel, n, size, layout):
    path = real(rel)
    assert detect_format(path) == "numpy"
    raw = np.load(path, allow_pickle=False)
    with open_recording(path) as r:
        assert r.info.event_count == n and r.info.metadata["layout"] == layout
        assert (r.width, r.height) == size  # no size in the file: largest x/y + 1
        ev = r.read_all().events
    assert len(ev) == n
    if raw.dtype.names:
        assert (
            np.array_equal(ev.t, raw["t"])
            and np.array_equal(ev.x, raw["x"])
            and np.array_equal(ev.p, np.where(raw["p"] > 0, 1, -1))
        )
    else:
        assert np.array_equal(ev.x, raw[0]) and np.array_equal(ev.y, raw[1]) and np.array_equal(ev.t, raw[2])


@pytest.mark.real_data
def test_real_npy_streams_in_chunks_from_a_memory_map(real):
    path = real("npy/expelliarmus_decoded_evt3_sample.npy")
    r = NumpyReader(path, width=1280, height=720, chunk_events=50000)
    assert isinstance(r._cols.arr, np.memmap)
    sizes = [len(c.events) for c in r.chunks()]
    assert max(sizes) == 50000 and sum(sizes) == 219596


def _structured(n=10):
    dt = np.dtype(
        {
            "names": ["t", "x", "y", "p"],
            "formats": ["<i8", "<i2", "<i2", "u1"],
            "offsets": [0, 8, 10, 12],
            "itemsize": 16,
        }
    )
    a = np.zeros(n, dt)
    a["t"] = np.arange(n) * 3
    a["x"] = np.arange(n) % 7
    a["y"] = np.arange(n) % 5
    a["p"] = np.arange(n) % 2
    return a


def test_structured_with_padding_and_aliases(tmp_path):
    a = _structured()
    np.save(tmp_path / "a.npy", a)
    ev = NumpyReader(tmp_path / "a.npy").read_all().events
    assert ev.t.tolist() == a["t"].tolist() and ev.p.tolist() == np.where(a["p"] > 0, 1, -1).tolist()
    b = np.zeros(3, [("timestamp", "<u8"), ("x", "<u2"), ("y", "<u2"), ("polarity", "?")])
    b["timestamp"] = [1, 2, 3]
    b["polarity"] = [True, False, True]
    np.save(tmp_path / "b.npy", b)
    assert NumpyReader(tmp_path / "b.npy").read_all().events.p.tolist() == [1, -1, 1]


def test_float_seconds_are_rounded_to_microseconds(tmp_path):
    b = np.zeros(2, [("t", "<f8"), ("x", "<u2"), ("y", "<u2"), ("p", "i1")])
    b["t"] = [0.0000015, 1.25]
    b["p"] = [-1, 1]
    np.save(tmp_path / "f.npy", b)
    assert NumpyReader(tmp_path / "f.npy").read_all().events.t.tolist() == [2, 1250000]


@pytest.mark.parametrize("transpose", [False, True])
def test_plain_arrays_rows_or_columns_guessed(tmp_path, transpose):
    t = np.array([0, 5, 5, 9, 20])
    x = np.array([3, 1, 4, 1, 5])
    y = np.array([2, 7, 1, 8, 2])
    p = np.array([0, 1, 1, 0, 1])
    arr = np.stack([p, y, t, x])  # an unusual order: p y t x
    np.save(tmp_path / "a.npy", arr.T if transpose else arr)
    r = NumpyReader(tmp_path / "a.npy", columns="pytx")
    ev = r.read_all().events
    assert ev.t.tolist() == t.tolist() and ev.x.tolist() == x.tolist() and ev.y.tolist() == y.tolist()
    # guessed: t is the non-decreasing row, p the 0/1 row, then x, y in order (so here x<->y swap)
    g = NumpyReader(tmp_path / "a.npy").read_all().events
    assert g.t.tolist() == t.tolist() and g.p.tolist() == [-1, 1, 1, -1, 1]


def test_npz_round_trip_with_side_streams(tmp_path):
    ev = Events(
        np.arange(100) * 10, np.arange(100) % 40, np.arange(100) % 30, np.where(np.arange(100) % 3, 1, -1), 40, 30
    )
    frames = Frames(np.array([0, 500]), np.arange(2 * 30 * 40, dtype=np.uint8).reshape(2, 30, 40), np.array([100, 100]))
    imu = Imu(np.array([1, 2]), np.ones((2, 3)), np.zeros((2, 3)), np.array([25.0, 25.5], np.float32))
    trig = Triggers(np.array([7]), np.array([2]))
    path = tmp_path / "out.npz"
    with open_writer(path, 40, 30, metadata={"camera": "test"}) as w:
        assert isinstance(w, NpzWriter)
        w.write(RecordingChunk(ev[:50], frames=frames, imu=imu))
        w.write(RecordingChunk(ev[50:], triggers=trig))
    with np.load(path, allow_pickle=False) as z:
        assert {"t", "x", "y", "p", "width", "height", "metadata"} <= set(z.files)
        assert json.loads(str(z["metadata"])) == {"camera": "test"}
    assert detect_format(path) == "numpy"
    with open_recording(path) as r:
        assert (r.width, r.height) == (40, 30)
        assert set(r.info.streams) == {"events", "frames", "imu", "triggers"}
        back = r.read_all()
    assert back.events == ev
    assert np.array_equal(back.frames.images, frames.images) and back.frames.exposure_us.tolist() == [100, 100]
    assert np.array_equal(back.imu.accel, imu.accel) and back.triggers.kind.tolist() == [2]


def test_npz_writer_refuses_large_outputs(tmp_path):
    ev = Events(np.arange(20), np.zeros(20), np.zeros(20), np.ones(20), 4, 4)
    w = NpzWriter(tmp_path / "big.npz", 4, 4, max_events=15)
    w.write(ev[:10])
    with pytest.raises(FormatError, match=r"\.h5"):
        w.write(ev[10:])
    w.close()
    assert len(NumpyReader(tmp_path / "big.npz").read_all().events) == 10


def test_npz_with_a_single_array_member(tmp_path):
    np.savez(tmp_path / "s.npz", events=_structured(6))
    assert len(NumpyReader(tmp_path / "s.npz").read_all().events) == 6


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda p: np.save(p, np.zeros((3, 3))), "shape"),
        (lambda p: np.save(p, np.zeros(3, [("a", "i4")])), "fields"),
        (lambda p: np.save(p, np.array([{"a": 1}], dtype=object), allow_pickle=True), "NumPy"),
        (lambda p: p.write_bytes(b"\x93NUMPY\x01\x00garbage"), "NumPy"),
    ],
)
def test_unreadable_arrays_are_format_errors(tmp_path, make, match):
    p = tmp_path / "bad.npy"
    make(p)
    with pytest.raises(FormatError, match=match):
        NumpyReader(p)


def test_bad_polarity_and_negative_coordinates_point_at_the_event(tmp_path):
    a = _structured(5)
    a["p"][3] = 7
    np.save(tmp_path / "p.npy", a)
    r = NumpyReader(tmp_path / "p.npy")
    with pytest.raises(FormatError, match="polarity") as e:
        r.read_all()
    assert e.value.offset == r.data_offset + 3 * 16
    b = _structured(5)
    b["x"][2] = -1
    np.save(tmp_path / "n.npy", b)
    with pytest.raises(FormatError, match="negative"):
        NumpyReader(tmp_path / "n.npy", width=10, height=10).read_all()


def test_time_going_back_has_the_byte_offset(tmp_path):
    a = _structured(5)
    a["t"] = [0, 5, 3, 6, 7]
    np.save(tmp_path / "b.npy", a)
    r = NumpyReader(tmp_path / "b.npy")
    with pytest.raises(FormatError, match="backwards") as e:
        r.read_all()
    assert e.value.offset == r.data_offset + 2 * 16


def test_npz_writer_refuses_frames_of_different_shapes(tmp_path):
    w = NpzWriter(tmp_path / "f.npz", 4, 4)
    w.write(RecordingChunk(Events.empty(4, 4), frames=Frames(np.array([1]), np.zeros((1, 4, 4), np.uint8))))
    w.write(RecordingChunk(Events.empty(4, 4), frames=Frames(np.array([2]), np.zeros((1, 2, 2), np.uint8))))
    with pytest.raises(FormatError, match="different shapes"):
        w.close()


def test_float_arrays_need_whole_pixels_and_fortran_order_works(tmp_path):
    a = np.array([[0.0, 1.5, 2.0], [1.0, 1.0, 1.0], [0.0, 0.000002, 0.000003], [1.0, 0.0, 1.0]])
    np.save(tmp_path / "f.npy", a)
    with pytest.raises(FormatError, match="whole pixel"):
        NumpyReader(tmp_path / "f.npy", columns="xytp", width=4, height=4).read_all()
    b = np.asfortranarray(np.array([[1, 2, 3], [4, 5, 6], [10, 20, 30], [0, 1, 1]]).T)  # (N, 4), column-major
    np.save(tmp_path / "F.npy", b)
    ev = NumpyReader(tmp_path / "F.npy", columns="xytp").read_all().events
    assert ev.x.tolist() == [1, 2, 3] and ev.t.tolist() == [10, 20, 30] and ev.p.tolist() == [-1, 1, 1]


@pytest.mark.parametrize("member", ["x", "frames_t"])
@pytest.mark.parametrize("sized", [True, False])
def test_a_member_whose_crc_fails_is_a_format_error(tmp_path, member, sized):
    """A damaged byte inside a stored member only shows at the member's end (zip's CRC check):
    as a FormatError, when the sensor size must be found from the events (read in the
    constructor), and when the events or the side streams are streamed."""
    n = 5000
    rng = np.random.default_rng(0)
    cols = {"t": np.arange(n, dtype=np.int64), "x": rng.integers(0, 100, n).astype(np.uint16),
            "y": rng.integers(0, 80, n).astype(np.uint16), "p": np.ones(n, np.int8),
            "frames_t": np.arange(3, dtype=np.int64), "frames_images": np.zeros((3, 8, 8), np.uint8)}
    if sized:
        cols["meta"] = np.array(json.dumps({"width": 100, "height": 80}))
    path = tmp_path / "s.npz"
    np.savez(path, **cols)  # stored, not deflated: one byte changed keeps every header intact
    data = bytearray(path.read_bytes())
    # a byte of the member's array data, past its .npy header
    at = data.index(cols[member].tobytes()[:64]) + 40
    data[at] ^= 0x01
    path.write_bytes(bytes(data))
    with pytest.raises(FormatError, match="s.npz") as e:
        with open_recording(path) as r:
            r.read_all()
    assert "CRC" in str(e.value)
