"""``evsort render``: a montage PNG of data-set samples in each representation; bad choices are one-line errors."""

from __future__ import annotations

import numpy as np
import pytest

from evsort.app.cli.main import main
from evsort.app.cli.render import REPRESENTATIONS, display_image
from evsort.datasets.objects_h5 import ObjectDatasetWriter
from evsort.inspection.events import Events
from evsort.inspection.objects import ObjectSample


def _sample(k: int, roi: int = 24) -> ObjectSample:
    rng = np.random.default_rng(k)
    n = 3000
    t = np.sort(rng.integers(0, 12_000, n))
    ev = Events(t, rng.integers(0, roi, n), rng.integers(0, roi, n), rng.choice([-1, 1], n), roi, roi)
    track = np.column_stack([np.arange(0, 12_001, 1000), np.full(13, 100.0), np.full(13, 80.0), np.zeros(13),
                             np.zeros(13)])
    return ObjectSample(k, roi, ev, 0, 12_000, track, fully_visible_us=(1000, 11_000), label="a" if k % 2 else "b",
                        sensor_size=(200, 150))


@pytest.fixture
def dataset(tmp_path):
    path = tmp_path / "objs.h5"
    with ObjectDatasetWriter(path, 24, (200, 150), class_names=["a", "b"]) as w:
        for k in range(5):
            w.append(_sample(k))
    return path


@pytest.mark.parametrize("name", REPRESENTATIONS)
def test_every_representation_displays_as_an_image_in_0_1(name):
    s = _sample(1)
    s.window_us = (2000, 4500)
    img, caption = display_image(name, s)
    assert img.shape[:2] == (24, 24) and img.min() >= 0 and img.max() <= 1 and caption


def test_render_writes_a_png(dataset, tmp_path, capsys):
    pytest.importorskip("matplotlib")
    out = tmp_path / "m.png"
    code = main(["render", str(dataset), "--repr", "hats", "--samples", "4", "--curve", "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    code = main(["render", str(dataset), "--repr", "reconstruction", "--window", "random", "--out", str(out)])
    assert code == 0


def test_render_bad_choices_are_one_line_errors(dataset, tmp_path, capsys):
    code = main(["render", str(dataset), "--repr", "hat", "--out", str(tmp_path / "m.png")])
    err = capsys.readouterr().err
    assert code == 2 and "unknown representation 'hat'" in err and len(err.strip().splitlines()) == 1
    code = main(["render", str(dataset), "--window", "best", "--out", str(tmp_path / "m.png")])
    assert code == 2 and "unknown window 'best'" in capsys.readouterr().err
    code = main(["render", str(tmp_path / "missing.h5"), "--out", str(tmp_path / "m.png")])
    assert code == 2 and "no such file" in capsys.readouterr().err
