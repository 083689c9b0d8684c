"""Known-answer tests of the cluster split (plugins/tracking/_split.py): touching outlines become two objects."""

import numpy as np
import pytest

from evsort.plugins.tracking import _split as S
from evsort.plugins.tracking._layout import EventColumns, Measurements

from .test_crowded import apart


def _ring(cx, cy, a, b, n=600, arcs=False):
    """Events on the outline of an ellipse (half axes a along x, b along y); ``arcs``: only its front and back."""
    phi = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    if arcs:  # the flanks parallel to the motion (x) give no events
        phi = phi[np.abs(np.cos(phi)) > 0.5]
    x = np.rint(cx + a * np.cos(phi)).astype(np.uint16)
    y = np.rint(cy + b * np.sin(phi)).astype(np.uint16)
    return x, y


def _events(parts):
    x = np.concatenate([p[0] for p in parts])
    y = np.concatenate([p[1] for p in parts])
    t = np.full(x.shape[0], 900, np.int64)
    pol = np.concatenate([p[2] if len(p) > 2 else np.ones(len(p[0]), np.int8) for p in parts])
    return EventColumns(x, y, t, pol)


def _split(parts, centre, half, object_px=60.0, motion=(0.0, 0.0)):
    measured = Measurements(np.array([centre], float), np.zeros(1), np.array([half], float))
    return S.split_clusters(_events(parts), 1000, measured, object_px, 100.0, 3.0, np.array(motion), (346.0, 260.0))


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


def _polar_ring(cx, cy, a, b, front_only=False):
    """A ring's events with the polarity of an outline moving along +x: ON on its front half, OFF on its back;
    ``front_only``: its front arc alone (the rest still off the sensor)."""
    phi = np.linspace(0.0, 2.0 * np.pi, 600, endpoint=False)
    if front_only:
        phi = phi[np.cos(phi) > 0.5]
    x = np.rint(cx + a * np.cos(phi)).astype(np.uint16)
    y = np.rint(cy + b * np.sin(phi)).astype(np.uint16)
    return x, y, np.where(np.cos(phi) > 0, 1, -1).astype(np.int8)


@pytest.mark.parametrize("moving", [True, False])
def test_a_leading_arc_entering_right_behind_an_object_is_split_off_once_objects_move(moving):
    # a 50 x 30 px bean and, 3 px behind it, the front arc of one entering the view at x = 0: together 65 px,
    # under object_px, so only the arc behind the bean's trailing arc says that they are two
    bean = _polar_ring(60, 80, 25, 15)
    entering = _polar_ring(7, 82, 25, 15, front_only=True)
    motion = (4.4, 0.0) if moving else (0.0, 0.0)
    cen, _, half = _split([bean, entering], (52.0, 80.0), (33.0, 15.0), object_px=72.0, motion=motion)
    if not moving:  # nothing says which side leads: left as measured
        assert cen.tolist() == [[52.0, 80.0]]
        return
    assert cen.shape == (2, 2)
    got = cen[np.argsort(cen[:, 0])]
    assert np.allclose(got[1], [60, 80], atol=1.0) and np.allclose(half[np.argsort(cen[:, 0])][1], [25, 15], atol=2.0)
    assert 19 <= got[0, 0] <= 32 and abs(got[0, 1] - 82) <= 1.0  # the arc's own extent


def test_a_small_cluster_away_from_the_sensors_edge_is_left_alone():
    # the same pair in the middle of the view: nothing enters there, so it is not examined (two whole objects
    # that touch are larger than object_px and split as before)
    bean = _polar_ring(160, 80, 25, 15)
    entering = _polar_ring(107, 82, 25, 15, front_only=True)
    cen, _, _ = _split([bean, entering], (152.0, 80.0), (33.0, 15.0), object_px=72.0, motion=(4.4, 0.0))
    assert cen.tolist() == [[152.0, 80.0]]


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


def _moving_outline(cx, cy, r, n=720):
    """Events of a bright disc moving along +x: its leading half ON, its trailing half OFF."""
    phi = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    phi = phi[np.abs(np.cos(phi)) > 0.2]  # the flanks parallel to the motion give no events
    x = np.rint(cx + r * np.cos(phi)).astype(np.uint16)
    y = np.rint(cy + r * np.sin(phi)).astype(np.uint16)
    return x, y, np.where(np.cos(phi) > 0, 1, -1).astype(np.int8)


def _partition(parts, cen, half, preds, pred_half, with_merges=False, motion=(4.4, 0.0), outline=False, shapes=None):
    measured = Measurements(np.array(cen, float), np.zeros(len(cen)), np.array(half, float))
    preds = np.array(preds, float).reshape(-1, 2)
    shapes = np.zeros((len(preds), 3)) if shapes is None else shapes
    merges = S.partition_touching(
        _events(parts),
        1000,
        measured,
        (preds, np.array(pred_half, float).reshape(-1, 2), shapes),
        3.0,
        60.0,
        np.array(motion, float),
        -1,
        outline,
    )
    return (measured, merges) if with_merges else measured


def test_two_discs_in_contact_are_measured_from_their_own_outlines():
    # two r = 20 discs touching at x = 120 (no gap: one 8-connected outline); measured pulled 3 px toward
    # each other with inflated extents, as the nearest-centre extent pass gives them
    parts = [_moving_outline(100, 100, 20), _moving_outline(140, 100, 20)]
    got = _partition(
        parts, [(103, 100), (137, 100)], [(23, 20), (23, 20)], [(100.5, 100), (139.5, 100)], [(20, 20)] * 2
    )
    assert np.allclose(got.centres, [[100, 100], [140, 100]], atol=1.0)
    assert np.allclose(got.halves, [[20, 20], [20, 20]], atol=1.5)
    assert np.allclose(got.ages, 100.0)


def test_touching_discs_without_tracks_are_separated_from_their_measured_boxes():
    parts = [_moving_outline(100, 100, 20), _moving_outline(140, 100, 20)]
    got = _partition(parts, [(102, 100), (138, 100)], [(22, 20), (22, 20)], np.empty((0, 2)), np.empty((0, 2)))
    assert np.allclose(got.centres, [[100, 100], [140, 100]], atol=1.0)


def test_discs_apart_are_left_as_measured():
    parts = [_moving_outline(100, 100, 20), _moving_outline(200, 100, 20)]
    got = _partition(parts, [(101, 100), (199, 100)], [(20, 20), (20, 20)], np.empty((0, 2)), np.empty((0, 2)))
    assert got.centres.tolist() == [[101, 100], [199, 100]]


def test_one_cluster_over_two_discs_in_contact_is_split_at_their_centres():
    # two r = 20 discs moving along +x that touch at x = 120 (one 8-connected outline), measured as one
    # 80 x 40 px cluster: the ON and OFF components apart give each disc its own two arcs
    parts = [_moving_outline(100, 100, 20), _moving_outline(140, 100, 20)]
    cen, _, half = _split(parts, (120.0, 100.0), (40.0, 20.0))
    assert cen.shape == (2, 2)
    order = np.argsort(cen[:, 0])
    assert np.allclose(cen[order], [[100, 100], [140, 100]], atol=1.0)
    assert np.allclose(half, [[20, 20], [20, 20]], atol=1.5)


@pytest.mark.parametrize("motion", [(4.4, 0.0), (0.0, 0.0)])  # the tracks' motion, or none known yet
def test_a_discs_front_and_back_measured_apart_are_proposed_as_one_object(motion):
    # one r = 20 disc moving along +x measured as two objects: its leading (ON) arc and its trailing
    # (OFF) arc, each with its own box, as two tracks that each kept one arc give them
    parts = [_moving_outline(100, 100, 20)]
    got, (merged, union) = _partition(
        parts, [(112, 100), (88, 100)], [(8, 19), (8, 19)], np.empty((0, 2)), np.empty((0, 2)), True, motion
    )
    assert merged.tolist() == [-1, 0]
    assert np.allclose(union[1, :4], [100, 100, 20, 20], atol=1.0)
    assert np.isclose(union[1, 4], 100.0)
    # the measurements themselves keep their own values (the tracks settle the merge)
    assert np.allclose(got.centres, [[112, 100], [88, 100]], atol=1.0)


def test_two_small_discs_in_a_row_each_with_both_arcs_are_not_merged():
    # two r = 12 discs touching along the motion: together they fit one object's box, but each
    # holds its own ON and OFF arc, so neither is another's half
    parts = [_moving_outline(100, 100, 12), _moving_outline(124, 100, 12)]
    got, (merged, _) = _partition(
        parts, [(100, 100), (124, 100)], [(12, 12), (12, 12)], np.empty((0, 2)), np.empty((0, 2)), with_merges=True
    )
    assert merged.tolist() == [-1, -1]
    assert np.allclose(got.centres, [[100, 100], [124, 100]], atol=1.0)


def test_halves_side_by_side_across_the_motion_are_not_merged():
    # an ON arc above an OFF arc (two objects' edges beside each other across the belt): the line between
    # them runs across the motion
    on = _moving_outline(100, 100, 20)
    top = (on[0][on[2] > 0], on[1][on[2] > 0] - 20, on[2][on[2] > 0])
    bottom = (on[0][on[2] < 0] + 16, on[1][on[2] < 0] + 20, on[2][on[2] < 0])
    _, (merged, _) = _partition(
        [top, bottom],
        [(112, 80), (104, 120)],
        [(8, 19), (8, 19)],
        np.empty((0, 2)),
        np.empty((0, 2)),
        with_merges=True,
    )
    assert merged.tolist() == [-1, -1]


def _tilted_outline(cx, cy, a, b, angle, n=900):
    """Events of an ellipse (half axes a, b, the first at ``angle``) moving along +x: leading edge ON, trailing
    OFF, the flanks parallel to the motion silent."""
    phi = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    ca, sa = np.cos(angle), np.sin(angle)
    normal_x = ca * np.cos(phi) / a - sa * np.sin(phi) / b  # x part of the outward normal (unnormalised)
    norm = np.hypot(np.cos(phi) / a, np.sin(phi) / b)
    keep = np.abs(normal_x / norm) > 0.2
    ex, ey = a * np.cos(phi[keep]), b * np.sin(phi[keep])
    x = np.rint(cx + ca * ex - sa * ey).astype(np.uint16)
    y = np.rint(cy + sa * ex + ca * ey).astype(np.uint16)
    return x, y, np.where(normal_x[keep] > 0, 1, -1).astype(np.int8)


def _outline_matrix(a, b, angle):
    """The outline ellipse's matrix (xx, xy, yy) of half axes a, b with the first at ``angle``."""
    r = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    m = r @ np.diag([a * a, b * b]) @ r.T
    return np.array([m[0, 0], m[0, 1], m[1, 1]])


@pytest.mark.parametrize("angles", [(0.785, 0.785), (0.785, 2.356), (0.6, 1.8), (2.4, 0.9), (0.3, 1.57)])
def test_beans_whose_boxes_overlap_are_measured_from_their_own_arcs_with_outlines(angles):
    # two 60 x 20 px beans side by side (parallel, crossed, slanted), their outlines 3 px apart: each one's box
    # holds much of the other; measured pulled toward each other; the tracks know where they are and their outlines
    a, b = 30.0, 10.0
    across = np.array([-np.sin(angles[0]), np.cos(angles[0])])
    centres = np.array([[150.0, 120.0], [150.0, 120.0] + apart([(a, b)] * 2, angles, across, 3.0) * across])
    parts = [_tilted_outline(cx, cy, a, b, g) for (cx, cy), g in zip(centres, angles)]
    boxes = [(np.hypot(a * np.cos(g), b * np.sin(g)), np.hypot(a * np.sin(g), b * np.cos(g))) for g in angles]
    shapes = np.array([_outline_matrix(a, b, g) for g in angles])
    pulled = centres + 0.3 * (centres[::-1] - centres)
    got = _partition(parts, pulled, boxes, centres, boxes, outline=True, shapes=shapes.copy())
    assert np.abs(got.centres - centres).max() <= 1.0
    assert np.allclose(got.halves, boxes, atol=1.5)


def test_the_outline_partition_learns_each_tracks_outline_from_its_own_events():
    # a lone tilted bean (no neighbour) teaches its track its outline: twice the second moments of its events
    a, b, angle = 30.0, 12.0, 0.5
    parts = [_tilted_outline(150, 120, a, b, angle, n=3000)]
    shapes = np.zeros((1, 3))
    box = (np.hypot(a * np.cos(angle), b * np.sin(angle)), np.hypot(a * np.sin(angle), b * np.cos(angle)))
    _partition(parts, [(150, 120)], [box], [(150, 120)], [box], outline=True, shapes=shapes)
    xx, xy, yy = shapes[0]
    lam, vec = np.linalg.eigh(np.array([[xx, xy], [xy, yy]]))
    # the long axis (measured 4.8° off: the flanks parallel to the motion are silent, which tilts the moments)
    assert np.degrees(abs(np.arctan2(vec[1, 1], vec[0, 1]) % np.pi - angle)) <= 8.0
    assert lam[1] > 3 * lam[0]
