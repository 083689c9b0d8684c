"""Every real sample in ``../shared/data/real`` that has a reader reads to the figures of ``SOURCES.md``.

The table below copies SOURCES.md: event count and sensor size per file. Where
the file has no sensor size in it (SOURCES.md marks the size "≥": the largest
x/y in the data) the reader's size must be at least that. A file "has a reader"
when a registered reader claims its extension; such a file must then be read
without error. The tests skip when ``../shared`` is absent.

Cross-format checks: files that hold the same recording in two formats decode
to the same events, and the readers agree with the peer decoders (faery,
dv-processing) where those read the format.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from evsort.inspection.io import READERS, open_recording
from evsort.inspection.recording_stats import RecordingStats

pytestmark = pytest.mark.real_data


@dataclass(frozen=True)
class Expected:
    path: str
    width: int
    height: int
    events: int | None
    #: True: the size is in the file header and must match; False: a lower bound ("≥").
    exact_size: bool = True
    frames: int | None = None
    imu: int | None = None


# From ../shared/data/real/SOURCES.md (the "sensor / res." and "events" columns).
SOURCES = [
    Expected("aedat4/dvxplorer_320x240_tonic_sample.aedat4", 320, 240, 111954, imu=475),
    Expected("aedat4/davis346_trimmed_eventvisionlib_sample.aedat4", 346, 260, 6676, frames=4, imu=160),
    Expected("aedat2/dvs128_jaer_2017-03-21_short.aedat", 128, 128, 130114),
    Expected("aedat2/dvs128_jaer_2017-03-21T16-00-20.aedat", 128, 128, 370039),
    Expected("aedat2/davis240c_IMU_rotDisk.aedat", 240, 180, 374296),
    Expected("aedat2/davis240c_IMU_translBoxes.aedat", 240, 180, 162771),
    Expected("evt2/gen3_640x480_sparklers_cut.raw", 640, 480, 521252),
    Expected("evt2/gen3_640x480_expelliarmus_evt2_sample.raw", 640, 480, 539481),
    Expected("evt3/gen41_1280x720_expelliarmus_evt3_sample.raw", 1280, 720, 219596),
    Expected("evt3/gen41_1280x720_pedestrians_cut_5000ev.raw", 1280, 720, 5000),
    Expected("dat/atis_ncars_obj_004397_td.dat", 54, 61, 4407, exact_size=False),
    Expected("dat/atis_ncars_tonic_sample.dat", 78, 42, 2009, exact_size=False),
    Expected("rpg_txt/davis240c_shapes_rotation_30k_events.txt", 240, 180, 30000, exact_size=False),
    Expected("rpg_txt/davis240c_boxes_rotation_30k_events.txt", 240, 180, 30000, exact_size=False),
    # structured .npy holds no sensor size: lower bounds are the largest x/y + 1 in the data
    Expected("npy/expelliarmus_decoded_evt3_sample.npy", 1, 1, 219596, exact_size=False),
    Expected("npy/expelliarmus_decoded_pedestrians_cut_5000ev.npy", 1, 1, 5000, exact_size=False),
    Expected("npy/expelliarmus_decoded_ncars_obj_004397.npy", 54, 61, 4407, exact_size=False),
    Expected("npy/edat24_davis240c_pick_example_events.npy", 1, 1, 118558, exact_size=False),
    Expected("npy/edat24_davis240c_screw_example_events.npy", 1, 1, 139212, exact_size=False),
    Expected("es/atis_cropped_30x32_cpphots_trcl0.es", 30, 32, 2628),
    Expected("atis_bin/nmnist_tonic_sample.bin", 1, 1, 4325, exact_size=False),
    Expected("atis_bin/ncaltech101_faces_easy_0001.bin", 151, 173, 67445, exact_size=False),
    # ROS bags: SOURCES.md gives packets and sizes, not event counts
    Expected("rosbag/ros2_evt3_640x480_event_camera_py_test_events_1.db3", 640, 480, None),
    Expected("rosbag/ros2_libcaer_640x480_rollover_0.db3", 640, 480, None),
    Expected("rosbag/ros2_evt3_1280x720_trigger_0.db3", 1280, 720, None),
]


def _claimed(path) -> bool:
    name = str(path).lower()
    return any(name.endswith(ext) for cls in READERS.values() for ext in cls.extensions)


def _open(real, rel):
    path = real(rel)
    if not _claimed(path):
        pytest.skip(f"no registered reader claims {path.suffix} files yet")
    return open_recording(path)


@pytest.mark.parametrize("exp", SOURCES, ids=[e.path for e in SOURCES])
def test_real_file_matches_sources(real, exp):
    stats = RecordingStats()
    max_x = max_y = -1
    with _open(real, exp.path) as r:
        for chunk in r.chunks():
            stats.add(chunk)
            ev = chunk.events
            if len(ev):
                max_x, max_y = max(max_x, int(ev.x.max())), max(max_y, int(ev.y.max()))
        w, h = r.width, r.height
    s = stats.summary()
    if exp.events is not None:
        assert s.events == exp.events
    else:
        assert s.events > 0
    if exp.exact_size:
        assert (w, h) == (exp.width, exp.height)
    else:
        assert w >= max(exp.width, max_x + 1) and h >= max(exp.height, max_y + 1)
    if exp.frames is not None:
        assert s.frames == exp.frames
    if exp.imu is not None:
        assert s.imu == exp.imu


def _all(real, rel):
    with _open(real, rel) as r:
        return r.read_all().events


def test_dat_and_its_npy_decode_are_the_same_events(real):
    dat = _all(real, "dat/atis_ncars_obj_004397_td.dat")
    npy = _all(real, "npy/expelliarmus_decoded_ncars_obj_004397.npy")
    for c in "txyp":
        assert np.array_equal(getattr(dat, c), getattr(npy, c)), c


@pytest.mark.parametrize(
    "raw, npy",
    [
        ("evt3/gen41_1280x720_expelliarmus_evt3_sample.raw", "npy/expelliarmus_decoded_evt3_sample.npy"),
        ("evt3/gen41_1280x720_pedestrians_cut_5000ev.raw", "npy/expelliarmus_decoded_pedestrians_cut_5000ev.npy"),
    ],
)
def test_evt3_and_expelliarmus_npy_agree_on_pixels_and_polarity(real, raw, npy):
    """SOURCES.md: expelliarmus's x/y/p are right, its timestamps are not (so t is not compared)."""
    a, b = _all(real, raw), _all(real, npy)
    for c in "xyp":
        assert np.array_equal(getattr(a, c), getattr(b, c)), c


def _faery_events(path):
    faery = pytest.importorskip("faery")
    parts = list(faery.events_stream_from_file(path))
    arr = np.concatenate(parts) if parts else np.empty(0, faery.EVENTS_DTYPE)
    return arr["t"].astype(np.int64), arr["x"], arr["y"], np.where(arr["on"], 1, -1)


def _expelliarmus_events(path, encoding):
    expelliarmus = pytest.importorskip("expelliarmus")
    arr = expelliarmus.Wizard(encoding=encoding).read(str(path))
    return arr["t"].astype(np.int64), arr["x"], arr["y"], np.where(arr["p"] > 0, 1, -1)


# (file, peer, timestamp tolerance in µs)
PEER_FILES = [
    ("evt2/gen3_640x480_sparklers_cut.raw", "faery", 0),
    ("evt2/gen3_640x480_expelliarmus_evt2_sample.raw", "faery", 0),
    ("evt2/gen3_640x480_expelliarmus_evt2_sample.raw", "expelliarmus", 0),
    # faery reads no DAT "2d" event type; expelliarmus does (SOURCES.md: both agree on DAT)
    ("dat/atis_ncars_obj_004397_td.dat", "expelliarmus", 0),
    ("dat/atis_ncars_tonic_sample.dat", "expelliarmus", 0),
    ("es/atis_cropped_30x32_cpphots_trcl0.es", "faery", 0),
    # EVT3: SOURCES.md finds faery equal to a decoder written from the format's spec on the
    # pedestrians cut and within 11 µs on evt3_sample; expelliarmus is off by multiples of 4096 µs.
    ("evt3/gen41_1280x720_pedestrians_cut_5000ev.raw", "faery", 0),
    ("evt3/gen41_1280x720_expelliarmus_evt3_sample.raw", "faery", 16),
]


@pytest.mark.parametrize("rel, peer, t_tol", PEER_FILES, ids=[f"{f}-{p}" for f, p, _ in PEER_FILES])
def test_reader_agrees_with_peer(real, rel, peer, t_tol):
    ev = _all(real, rel)
    path = real(rel)
    t, x, y, p = _faery_events(path) if peer == "faery" else _expelliarmus_events(path, path.parent.name)
    assert len(ev) == len(t)
    assert np.array_equal(ev.x, x) and np.array_equal(ev.y, y) and np.array_equal(ev.p, p)
    assert int(np.abs(ev.t - t).max(initial=0)) <= t_tol


@pytest.mark.parametrize("rel", [e.path for e in SOURCES if e.path.startswith("aedat4/")])
def test_aedat4_reader_agrees_with_dv_processing(real, rel):
    dv = pytest.importorskip("dv_processing")
    ev = _all(real, rel)
    rec = dv.io.MonoCameraRecording(str(real(rel)))
    parts = []
    while rec.isRunning():
        b = rec.getNextEventBatch()
        if b is not None and len(b):
            parts.append(b.numpy())
    arr = np.concatenate(parts)
    assert len(ev) == len(arr)
    assert np.array_equal(ev.t, arr["timestamp"]) and np.array_equal(ev.x, arr["x"]) and np.array_equal(ev.y, arr["y"])
    assert np.array_equal(ev.p, np.where(arr["polarity"] > 0, 1, -1))
