"""A map-style dataset over an object data-set file, for torch's ``DataLoader`` or plain Python.

torch is optional: this module imports it only when asked for tensors or for
the real ``torch.utils.data.Dataset`` base class. The wrapper has ``__len__`` and
``__getitem__``, which is all a ``DataLoader`` needs from a map-style dataset, and it
pickles as the file's path and selection, so loader worker processes reopen
the file themselves (an h5py handle must not cross a fork).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from evsort.inspection.objects import ObjectSample

from .objects_h5 import ObjectDataset


def _torch():
    try:
        import torch
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError("torch is not installed; install the 'ml' extra: pip install 'evsort[ml]'") from e
    return torch


class ObjectTorchDataset:
    """Samples of an object data set as ``(input, target)`` pairs.

    Parameters
    ----------
    data : str, os.PathLike or ObjectDataset
        The data-set file, or an opened (possibly subset) :class:`ObjectDataset`.
    transform : callable, optional
        ``transform(sample) -> input``; turns an :class:`ObjectSample` into what the
        model eats (a representation, a tensor). Without one the input is the
        sample itself.
    target_transform : callable, optional
        Applied to the integer class index (-1 for unlabelled samples).
    indices : array_like of int, optional
        Use only these samples.

    Examples
    --------
    >>> ds = ObjectTorchDataset("balls.h5", transform=lambda s: my_hats(s.windowed_events()))
    >>> loader = torch.utils.data.DataLoader(ds, batch_size=32, shuffle=True, num_workers=2)
    """

    def __init__(
        self,
        data,
        transform: Callable[[ObjectSample], object] | None = None,
        target_transform: Callable[[int], object] | None = None,
        indices=None,
    ):
        self.data = data if isinstance(data, ObjectDataset) else ObjectDataset(data)
        if indices is not None:
            self.data = self.data.subset(indices)
        self.transform = transform
        self.target_transform = target_transform

    def __len__(self) -> int:
        return len(self.data)

    def __getitem__(self, i):
        sample = self.data[i]
        x = sample if self.transform is None else self.transform(sample)
        y = int(self.data.labels[i])
        if self.target_transform is not None:
            y = self.target_transform(y)
        return x, y

    @property
    def class_names(self) -> list[str]:
        return self.data.class_names

    @property
    def targets(self) -> np.ndarray:
        """Class index of every sample, e.g. for a weighted sampler."""
        return self.data.labels

    def subset(self, indices) -> "ObjectTorchDataset":
        return ObjectTorchDataset(self.data.subset(indices), self.transform, self.target_transform)

    def as_torch(self):
        """The same dataset as a real ``torch.utils.data.Dataset`` subclass instance (needs torch)."""
        torch = _torch()
        wrapped = self

        class _Dataset(torch.utils.data.Dataset):
            def __len__(self):
                return len(wrapped)

            def __getitem__(self, i):
                return wrapped[i]

        return _Dataset()


def event_tensor(sample: ObjectSample, *, window: bool = True):
    """The sample's events as an ``(n, 4)`` float32 tensor of ``t - t0`` (µs), x, y, p (needs torch).

    ``window=True`` uses only the window a windowing stage picked, when there is one.
    """
    torch = _torch()
    ev = sample.windowed_events() if window else sample.events
    arr = np.empty((len(ev), 4), np.float32)
    if len(ev):
        arr[:, 0] = ev.t - ev.t[0]
    arr[:, 1] = ev.x
    arr[:, 2] = ev.y
    arr[:, 3] = ev.p
    return torch.from_numpy(arr)


def collate_events(batch):
    """Collate ``(events array, target)`` pairs of different lengths: one flat array plus offsets.

    Works on numpy arrays without torch, and on tensors when the inputs are tensors.
    Returns ``(values, offsets, targets)``; sample ``k`` is ``values[offsets[k]:offsets[k+1]]``.
    """
    xs, ys = zip(*batch)
    counts = np.array([len(x) for x in xs], dtype=np.int64)
    offsets = np.concatenate(([0], np.cumsum(counts)))
    if xs and type(xs[0]).__module__.startswith("torch"):
        torch = _torch()
        return torch.cat(list(xs)), torch.from_numpy(offsets), torch.as_tensor(ys)
    return np.concatenate(xs), offsets, np.asarray(ys)
