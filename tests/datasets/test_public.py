"""Public data-set layouts on fake trees made of real sample files copied into tmp_path."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from evsort.datasets.public import ClassFolderTree, NCaltech101, NCars, NMnist
from evsort.inspection.errors import FormatError
from evsort.inspection.events import Events


def _reader_for(path) -> None:
    """The format's reader must recognise the sample (the loaders read through it)."""
    from evsort.inspection.io import detect_format

    detect_format(path)


def _plant(src, dst_dir, names):
    dst_dir.mkdir(parents=True, exist_ok=True)
    for n in names:
        shutil.copyfile(src, dst_dir / n)


def test_ncars_tree_yields_events_and_labels(tmp_path, real):
    dat = real("dat/atis_ncars_obj_004397_td.dat")
    other = real("dat/atis_ncars_tonic_sample.dat")
    _reader_for(dat)
    root = tmp_path / "N-CARS"
    _plant(dat, root / "train" / "cars", ["obj_004397_td.dat", "obj_000001_td.dat"])
    _plant(other, root / "train" / "background", ["obj_000002_td.dat"])
    _plant(other, root / "test" / "cars", ["obj_000003_td.dat"])
    _plant(dat, root / "test" / "background", ["obj_000004_td.dat"])
    (root / "train" / "cars" / "README.txt").write_text("not a sample")
    train = NCars(root, "train")
    assert len(train) == 3 and train.class_names == ["background", "cars"]
    assert train.labels.tolist() == [0, 1, 1] and train.class_counts() == {"background": 1, "cars": 2}
    got = list(train)
    assert [lab for _, lab in got] == ["background", "cars", "cars"]
    ev, _ = got[1]
    assert isinstance(ev, Events) and len(ev) == 4407 and ev.sensor_size == (120, 100)
    assert np.all(np.diff(ev.t) >= 0)
    assert len(got[0][0]) == 2009
    test = NCars(root, "test")
    assert len(test) == 2 and test.labels.tolist() == [0, 1] and len(test[0][0]) == 4407
    with pytest.raises(FormatError, match="no 'val' folder"):
        NCars(root, "val")


def test_nmnist_and_ncaltech_bin_trees(tmp_path, real):
    nm = real("atis_bin/nmnist_tonic_sample.bin")
    cal = real("atis_bin/ncaltech101_faces_easy_0001.bin")
    _reader_for(nm)
    root = tmp_path / "NMNIST"
    for d in ("0", "3", "7"):
        _plant(nm, root / "Train" / d, [f"{d}0001.bin"])
    _plant(nm, root / "Test" / "5", ["00001.bin"])
    train = NMnist(root, "train")  # folder names match without case
    assert train.class_names == ["0", "3", "7"] and len(train) == 3
    ev, label = train[-1]
    assert label == "7" and len(ev) == 4325 and ev.sensor_size == (34, 34)
    assert NMnist(root, "Test")[0][1] == "5"

    croot = tmp_path / "Caltech101"
    _plant(cal, croot / "Faces_easy", ["image_0001.bin", "image_0002.bin"])
    _plant(nm, croot / "airplanes", ["image_0001.bin"])
    cal_set = NCaltech101(croot)
    assert cal_set.class_names == ["Faces_easy", "airplanes"] and cal_set.labels.tolist() == [0, 0, 1]
    ev, label = cal_set[0]
    assert label == "Faces_easy" and len(ev) == 67445 and ev.sensor_size == (240, 180)


def test_tree_listing_and_errors_without_reading(tmp_path):
    root = tmp_path / "set"
    for cls, names in {"b": ["2.bin", "1.BIN"], "a": ["x.bin"], "empty": [], "c": ["notes.txt"]}.items():
        (root / cls).mkdir(parents=True)
        for n in names:
            (root / cls / n).write_bytes(b"\0")
    tree = ClassFolderTree(root, (".bin",))
    assert tree.class_names == ["a", "b"]  # folders without samples are no class
    assert [p.name for p in tree.files] == ["x.bin", "1.BIN", "2.bin"]
    assert [tree.label_name(i) for i in range(3)] == ["a", "b", "b"]
    with pytest.raises(IndexError):
        tree[3]
    picked = ClassFolderTree(root, (".bin",), classes=["b", "a"])
    assert picked.labels.tolist() == [0, 0, 1]
    with pytest.raises(FormatError, match="no class folder 'z'"):
        ClassFolderTree(root, (".bin",), classes=["z"])
    with pytest.raises(FormatError, match="no .dat files"):
        ClassFolderTree(root, (".dat",))
    with pytest.raises(FormatError, match="no such folder"):
        ClassFolderTree(tmp_path / "absent", (".bin",))
