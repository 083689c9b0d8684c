"""Montages of what each classifier input shows, per class, for looking at (docs/results/README.md, fifth session).

``python docs/results/look.py balls1000.h5 docs/results/balls1000`` writes

- ``look_representations.png``: per row one sample (3 per class, classes top to bottom); columns: the DAVIS frames
  (3 of the sample's frames, repeated when it has fewer), the 4 recency frames of ``cnn_recency``, signed event
  counts (ON - OFF) of 2.5 ms windows at 20 / 50 / 80 % of the span, all event counts of the span, the CBW
  reconstruction;
- ``look_windows.png``: per row one sample (2 per class): the 8 signed-count windows of the ``cnn_windows`` row,
  then the 8 spike tensors of ``snn_surrogate_votes`` (summed over their 12 bins).

``python docs/results/look.py beans.h5 OUT 12 345 ...`` draws the given samples instead (data-set indices, e.g. the
misclassified ones that ``evsort evaluate --errors`` lists), one row each in that order, into
``look_samples_representations.png`` and ``look_samples_windows.png``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from PIL import Image

from evsort.datasets.objects_h5 import ObjectDataset
from evsort.plugins.classifiers import inputs
from evsort.plugins.classifiers.methods import vote_frames


def _grey(a: np.ndarray, signed: bool = False) -> np.ndarray:
    a = np.asarray(a, np.float32)
    if signed:
        m = float(np.abs(a).max()) or 1.0
        return ((a / m * 0.5 + 0.5) * 255).clip(0, 255).astype(np.uint8)
    span = float(a.max() - a.min()) or 1.0
    return ((a - a.min()) / span * 255).astype(np.uint8)


def _row(tiles: list[np.ndarray]) -> np.ndarray:
    sep = np.full((tiles[0].shape[0], 2), 128, np.uint8)
    return np.hstack([x for t in tiles for x in (t, sep)])


def _save(rows: list[np.ndarray], path: Path) -> None:
    width = max(r.shape[1] for r in rows)
    img = np.vstack([np.pad(r, ((0, 2), (0, width - r.shape[1])), constant_values=200) for r in rows])
    Image.fromarray(img).save(path, optimize=True)


def representations_row(s, roi: int) -> np.ndarray:
    ev = inputs.window_events(s, {"kind": "full"})
    t0, t1 = int(ev.t[0]), int(ev.t[-1])
    tiles = []
    fr = s.frames
    if fr is not None and len(fr):
        picks = np.linspace(0, len(fr) - 1, 3).astype(int)
        tiles += [_grey(np.asarray(fr.images[k], np.float32)[:roi, :roi]) for k in picks]
    tiles += [_grey(f[0]) for f in vote_frames([s], {"roi_size": roi, "params": {"frames": 4}})]
    for share in (0.2, 0.5, 0.8):
        a = int(t0 + share * (t1 - t0))
        h = inputs.histogram(ev.time_slice(a, a + 2500), roi, {}, s)
        tiles.append(_grey(h[1] - h[0], signed=True))
    tiles.append(_grey(np.sqrt(inputs.histogram(ev, roi, {}, s).sum(axis=0))))
    tiles.append(_grey(inputs.sample_input(s, inputs.default_spec(roi, "reconstruction", "cbw"))[0]))
    return _row(tiles)


def windows_row(s, roi: int) -> np.ndarray:
    counts = vote_frames([s], {"roi_size": roi, "params": {"frames": 8, "frame": "histogram", "frame_us": 2500}})
    spikes = vote_frames(
        [s], {"roi_size": roi, "params": {"frames": 8, "frame": "spikes", "frame_us": 2500, "bins": 12, "pool": 2}}
    )
    tiles = [_grey(f[1] - f[0], signed=True) for f in counts]
    tiles += [np.kron(_grey(f.sum(axis=0)), np.ones((2, 2), np.uint8))[:roi, :roi] for f in spikes]
    return _row(tiles)


def main(dataset: str, out_dir: str, indices: list[int] | None = None) -> None:
    ds = ObjectDataset(dataset)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    roi = ds.roi_size
    if indices:
        _save([representations_row(ds[i], roi) for i in indices], out / "look_samples_representations.png")
        _save([windows_row(ds[i], roi) for i in indices], out / "look_samples_windows.png")
        return
    per_class = [np.flatnonzero(ds.labels == c) for c in range(len(ds.class_names))]
    rows = [representations_row(ds[int(i)], roi) for idx in per_class for i in idx[:3]]
    _save(rows, out / "look_representations.png")
    _save([windows_row(ds[int(i)], roi) for idx in per_class for i in idx[3:5]], out / "look_windows.png")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], [int(a) for a in sys.argv[3:]])
