"""A labelled data set stored as one recording file per sample in one folder per class."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

from evsort.inspection.errors import FormatError
from evsort.inspection.events import Events


def _child_dir(parent: Path, name: str) -> Path | None:
    """``parent/name``, matching the folder name without regard to case (``Train`` / ``train``)."""
    exact = parent / name
    if exact.is_dir():
        return exact
    for p in parent.iterdir():
        if p.is_dir() and p.name.lower() == name.lower():
            return p
    return None


class ClassFolderTree:
    """Samples laid out as ``root[/split]/<class>/<sample><ext>``.

    Parameters
    ----------
    root : str or os.PathLike
        The data set's top folder.
    extensions : sequence of str
        File endings of samples (``".dat"``, ``".bin"``), compared without case.
    split : str, optional
        Sub-folder holding one part (``"train"``, ``"test"``); matched without case.
    classes : sequence of str, optional
        Class folders to use, in label order; default all sub-folders, sorted by name.
    format : str, optional
        Reader to use (default: detected per file).
    sensor_size : (int, int), optional
        The data set's sensor; a sample whose events fit in it gets it, so all
        samples share one size (headerless formats only know the largest pixel seen).

    Notes
    -----
    Listing the files is the only work done up front; each sample's events are
    read when it is asked for.
    """

    def __init__(
        self,
        root,
        extensions: Sequence[str],
        *,
        split: str | None = None,
        classes: Sequence[str] | None = None,
        format: str | None = None,
        sensor_size: tuple[int, int] | None = None,
    ):
        self.root = Path(root)
        if not self.root.is_dir():
            raise FormatError(self.root, "no such folder" if not self.root.exists() else "not a folder")
        base = self.root
        if split is not None:
            found = _child_dir(self.root, split)
            if found is None:
                subs = sorted(p.name for p in self.root.iterdir() if p.is_dir())
                raise FormatError(self.root, f"has no {split!r} folder (sub-folders: {', '.join(subs) or 'none'})")
            base = found
        self.base = base
        self.split = split
        self.format = format
        self.sensor_size = sensor_size
        exts = tuple(e.lower() for e in extensions)
        if classes is None:
            dirs = sorted((p for p in base.iterdir() if p.is_dir()), key=lambda p: p.name)
        else:
            dirs = []
            for c in classes:
                d = _child_dir(base, c)
                if d is None:
                    raise FormatError(base, f"has no class folder {c!r}")
                dirs.append(d)
        self.class_names: list[str] = []
        files: list[Path] = []
        labels: list[int] = []
        for d in dirs:
            members = sorted(p for p in d.iterdir() if p.is_file() and p.name.lower().endswith(exts))
            if not members and classes is None:
                continue
            self.class_names.append(d.name if classes is None else classes[len(self.class_names)])
            files += members
            labels += [len(self.class_names) - 1] * len(members)
        if not files:
            raise FormatError(base, f"no {'/'.join(exts)} files in class folders")
        self.files = files
        self.labels = np.asarray(labels, dtype=np.int64)

    def __len__(self) -> int:
        return len(self.files)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({os.fspath(self.base)!r}, n={len(self)}, classes={len(self.class_names)})"

    def label_name(self, i: int) -> str:
        return self.class_names[int(self.labels[i])]

    def read(self, i: int) -> Events:
        """Events of sample ``i`` (the whole file; samples of these data sets are short)."""
        from evsort.inspection.io import open_recording

        path = self.files[i]
        with open_recording(path, self.format) as reader:
            parts = list(reader.events())
            events = Events.concatenate(parts, reader.width, reader.height)
        if self.sensor_size is not None:
            w, h = self.sensor_size
            if not len(events) or (int(events.x.max()) < w and int(events.y.max()) < h):
                events = events.with_sensor(w, h)
        return events

    def __getitem__(self, i) -> tuple[Events, str]:
        n = len(self)
        i = int(i)
        if i < -n or i >= n:
            raise IndexError(f"sample {i} out of range: {self.base} holds {n} samples")
        i %= n
        return self.read(i), self.label_name(i)

    def __iter__(self) -> Iterator[tuple[Events, str]]:
        for i in range(len(self)):
            yield self[i]

    def class_counts(self) -> dict[str, int]:
        counts = np.bincount(self.labels, minlength=len(self.class_names))
        return {c: int(k) for c, k in zip(self.class_names, counts)}
