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
