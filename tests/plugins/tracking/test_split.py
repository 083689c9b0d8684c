"""Known-answer tests of the cluster split (plugins/tracking/_split.py): touching outlines become two objects."""

import numpy as np

from evsort.plugins.tracking import _split as S


def _ring(cx, cy, a, b, n=600, arcs=False):
    """Events on the outline of an ellipse (half axes a along x, b along y); ``arcs``: only its front and back."""
    phi = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    if arcs:  # the flanks parallel to the motion (x) give no events
        phi = phi[np.abs(np.cos(phi)) > 0.5]
    x = np.rint(cx + a * np.cos(phi)).astype(np.uint16)
    y = np.rint(cy + b * np.sin(phi)).astype(np.uint16)
    return x, y


def _split(parts, centre, half, object_px=60.0):
    x = np.concatenate([p[0] for p in parts])
    y = np.concatenate([p[1] for p in parts])
    t = np.full(x.shape[0], 900, np.int64)
    cen = np.array([centre], float)
    return S.split_clusters(x, y, t, 1000, cen, np.zeros(1), np.array([half], float), object_px, 100.0, 3.0)


def test_two_touching_outlines_side_by_side_become_two_objects_at_their_centres():
    # two 50 x 30 px beans one above the other, 3 px apart: measured as one 50 x 63 px cluster
    top = _ring(100, 80, 25, 15)
    bottom = _ring(100, 113, 25, 15)
    cen, age, half = _split([top, bottom], (100.0, 96.5), (25.0, 31.5))
    assert cen.shape == (2, 2)
    got = cen[np.argsort(cen[:, 1])]
    assert np.allclose(got, [[100, 80], [100, 113]], atol=1.0)
    assert np.allclose(half, [[25, 15], [25, 15]], atol=2.0)
    assert np.allclose(age, 100.0)


def test_a_cluster_that_fits_one_object_is_left_alone():
    one = _ring(100, 80, 25, 15)
    cen, _, half = _split([one], (100.0, 80.0), (25.0, 15.0))
    assert cen.tolist() == [[100.0, 80.0]] and half.tolist() == [[25.0, 15.0]]


def test_the_front_and_back_arcs_of_one_oversized_outline_stay_one_object():
    # one 70 px long outline whose flanks gave no events, measured 80 px long (stray events): its two
    # components together fit object_px
    one = _ring(100, 80, 35, 15, arcs=True)
    cen, _, _ = _split([one], (100.0, 80.0), (40.0, 15.0), object_px=75.0)
    assert cen.tolist() == [[100.0, 80.0]]  # the cluster as measured: not split


def test_a_small_third_component_does_not_become_an_object():
    top = _ring(100, 80, 25, 15)
    bottom = _ring(100, 113, 25, 15)
    speck = (np.full(20, 140, np.uint16), np.full(20, 96, np.uint16))
    cen, _, _ = _split([top, bottom, speck], (110.0, 96.5), (31.0, 31.5))
    assert cen.shape == (2, 2)
