"""The map-style dataset wrapper works without torch."""

from __future__ import annotations

import pickle
import sys

import numpy as np

from evsort.datasets.objects_h5 import ObjectDatasetWriter
from evsort.datasets.torch_dataset import ObjectTorchDataset, collate_events


def test_map_style_dataset_without_torch(tmp_path, samples, same_sample):
    path = tmp_path / "d.h5"
    with ObjectDatasetWriter(path, 60, (346, 260)) as w:
        for s in samples:
            w.append(s)
    ds = ObjectTorchDataset(path)
    assert len(ds) == len(samples) and ds.class_names == ["rings_0", "rings_1"]
    x, y = ds[3]
    same_sample(samples[3], x)
    assert y == ds.targets[3]
    feats = ObjectTorchDataset(
        path,
        transform=lambda s: np.stack([s.events.x, s.events.y], 1),
        target_transform=lambda k: k + 10,
        indices=[0, 1, 2],
    )
    assert len(feats) == 3
    arr, y = feats[1]
    assert arr.shape == (samples[1].n_events, 2) and y == ds.targets[1] + 10
    values, offsets, targets = collate_events([feats[0], feats[1]])
    assert offsets.tolist() == [0, samples[0].n_events, samples[0].n_events + samples[1].n_events]
    assert values.shape[0] == offsets[-1] and targets.tolist() == [feats[0][1], feats[1][1]]
    clone = pickle.loads(pickle.dumps(ObjectTorchDataset(path, indices=[5])))  # as DataLoader workers get it
    same_sample(samples[5], clone[0][0])
    sub = ds.subset([7, 8])
    assert len(sub) == 2 and sub.targets.tolist() == ds.targets[[7, 8]].tolist()


def test_importing_datasets_does_not_import_torch():
    import subprocess

    code = "import sys, evsort.datasets.torch_dataset, evsort.datasets.objects_h5; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "False"
