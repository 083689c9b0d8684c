"""Format detection of HDF5 files that are not recordings."""

import h5py
import numpy as np
import pytest

from evsort.inspection.errors import FormatError
from evsort.inspection.io import detect_format


def test_foreign_hdf5_names_what_it_holds(tmp_path):
    p = tmp_path / "other.h5"
    with h5py.File(p, "w") as f:
        f["weights"] = np.arange(3)
    with pytest.raises(FormatError, match=r"byte 0: HDF5 file without event data.*weights"):
        detect_format(p)


def test_object_data_set_points_to_dataset_info(tmp_path):
    from evsort.datasets.objects_h5 import ObjectDatasetWriter

    p = tmp_path / "objects.h5"
    with ObjectDatasetWriter(p, 60, (346, 260), class_names=["a"]):
        pass
    with pytest.raises(FormatError, match="labelled object data set.*evsort dataset info"):
        detect_format(p)


# what detection read goes to the reader open_recording makes ------------------------------
@pytest.mark.parametrize("fmt", ["evt3", "evt2", "aedat4", "npz"])
def test_open_recording_hands_what_detection_read_to_the_reader(tmp_path, fmt):
    from evsort.inspection.io import READERS, open_recording
    from evsort.inspection.io.base import SNIFF_BYTES
    from evsort.inspection.synthetic_recording import (
        producible_formats,
        write_synthetic_any,
    )

    ext = producible_formats()[fmt]  # the repo writes or encodes all four
    # one file shorter than what detection reads, one longer
    for n in (300, 40_000):
        p = write_synthetic_any(tmp_path / f"s{n}{ext}", n, fmt, width=64, height=48, seed=3)
        with open_recording(p) as via_detection:
            assert via_detection.sniffed_head == p.read_bytes()[:SNIFF_BYTES]
            a = via_detection.read_all().events
        with READERS[via_detection.format](p) as direct:
            assert direct.sniffed_head is None
            b = direct.read_all().events
        assert len(a) == len(b) > 0
        for col in "txyp":
            np.testing.assert_array_equal(getattr(a, col), getattr(b, col))


def test_the_hand_off_goes_to_one_reader_only(tmp_path):
    from evsort.inspection.io import base, open_recording
    from evsort.inspection.synthetic_recording import write_synthetic_any

    p = write_synthetic_any(tmp_path / "s.npz", 100, "npz", width=64, height=48, seed=3)
    open_recording(p).close()
    assert getattr(base._handoff, "seen", None) is None
    q = tmp_path / "broken.npz"
    q.write_bytes(p.read_bytes()[:200])
    with pytest.raises(FormatError):
        open_recording(q)
    assert getattr(base._handoff, "seen", None) is None
    # a reader of another file made while a hand-off waits does not take it
    base._handoff.seen = base._Sniffed(q, q.stat(), b"")
    try:
        with base.READERS["numpy"](p) as r:
            assert r.sniffed_head is None
    finally:
        base._handoff.seen = None
