"""Scene plans: the paper's timing and speeds, arrivals, randomisation, parameters."""

from __future__ import annotations

import math

import numpy as np
import pytest

from evsort.datasets.synthetic import SCENES, simulate
from evsort.datasets.synthetic import render as R
from evsort.datasets.synthetic.params import parse_cli_value
from evsort.inspection.errors import ConfigError


def _speed_at(o, t_us):
    m = o["motion"]
    tau = (t_us - m["t0_us"]) * 1e-6
    vx = m["v0_px_s"][0] + m["a_px_s2"][0] * tau
    vy = m["v0_px_s"][1] + m["a_px_s2"][1] * tau
    return math.hypot(vx, vy) / m["px_per_m"]


def test_free_fall_timing_and_speed_match_the_paper():
    plan = SCENES["freefall"].plan(300, seed=1)
    objs = plan.truth["objects"]
    full = np.array([o["t_fully_visible_us"][1] - o["t_fully_visible_us"][0] for o in objs]) / 1000
    assert 54 < full.mean() < 62  # "on average 58 ms completely visible"
    exit_speed = np.array([_speed_at(o, o["t_fully_visible_us"][1]) for o in objs])
    assert np.all((exit_speed > 1.15) & (exit_speed < 1.45))  # "about 1.3 m/s at the time of disappearance"
    assert abs(exit_speed.mean() - 1.3) < 0.05
    for o in objs[:20]:
        tr = np.array(o["track"], dtype=float)
        assert tr[0, 2] < 0 and tr[-1, 2] > 259  # enters at the top, leaves at the bottom
        assert np.all(np.diff(tr[:, 2]) > 0)  # falling
        dx = np.diff(tr[:, 1])
        assert np.all(dx > 0) or np.all(dx < 0)  # diagonal, one way
        assert 36 <= o["appearance"]["diameter_px"] <= 44
    # both directions occur, spin axes are random
    signs = {np.sign(o["motion"]["v0_px_s"][0]) for o in objs}
    assert signs == {-1.0, 1.0}
    axes = np.array([o["motion"]["spin_axis"] for o in objs])
    assert np.all(np.abs(np.linalg.norm(axes, axis=1) - 1) < 1e-5)
    assert np.abs(axes.mean(0)).max() < 0.15


def test_fully_visible_means_the_roi_inside_the_sensor():
    plan = SCENES["freefall"].plan(20, seed=2)
    roi = plan.roi_size
    for o in plan.truth["objects"]:
        a, b = o["t_fully_visible_us"]
        tr = np.array(o["track"], dtype=float)
        inside = tr[(tr[:, 0] >= a) & (tr[:, 0] <= b)]
        outside = tr[(tr[:, 0] < a - 200) | (tr[:, 0] > b + 200)]
        for t, x, y in inside:
            left, top = math.ceil(x - roi / 2 - 1e-6), math.ceil(y - roi / 2 - 1e-6)
            assert left >= 0 and top >= 0 and left + roi <= 346 and top + roi <= 260
        for t, x, y in outside:
            left, top = math.ceil(x - roi / 2 - 1e-6), math.ceil(y - roi / 2 - 1e-6)
            assert not (left >= 0 and top >= 0 and left + roi <= 346 and top + roi <= 260)


def test_conveyor_beans_ride_the_belt_and_sometimes_share_the_view():
    plan = SCENES["conveyor"].plan(200, seed=3)
    objs = plan.truth["objects"]
    speeds = np.array([o["motion"]["speed_m_s"] for o in objs])
    assert abs(speeds.mean() - 1.1) < 0.01 and speeds.std() < 0.03
    spans = [o["t_in_view_us"] for o in objs]
    overlapping = sum(1 for p, q in zip(spans, spans[1:]) if q[0] < p[1])
    assert 0.1 * len(objs) < overlapping < 0.9 * len(objs)
    # two beans never touch: at every shared millisecond their bounding circles stay apart
    for p, q in zip(objs, objs[1:]):
        tp = {int(t): (x, y) for t, x, y in p["track"]}
        for t, x, y in q["track"]:
            if int(t) in tp:
                px, py = tp[int(t)]
                rp = 0.56 * p["appearance"]["length_px"]
                rq = 0.56 * q["appearance"]["length_px"]
                assert math.hypot(x - px, y - py) > rp + rq
    assert {o["label"] for o in objs} == {"white", "borlotti"}
    assert plan.truth["roi_size"] == 90


def test_ranges_are_drawn_and_numbers_fixed():
    plan = SCENES["freefall"].plan(30, seed=4, spin_hz=(10, 35), diameter_px=40)
    spins = [o["motion"]["spin_hz"] for o in plan.truth["objects"]]
    assert min(spins) >= 10 and max(spins) <= 35 and np.std(spins) > 3
    assert all(o["appearance"]["diameter_px"] == 40 for o in plan.truth["objects"])
    assert plan.truth["params"]["spin_hz"] == [10.0, 35.0]
    # per-recording draws land in "resolved"
    a = SCENES["freefall"].plan(1, seed=4).truth["resolved"]["noise_hz"]
    b = SCENES["freefall"].plan(1, seed=5).truth["resolved"]["noise_hz"]
    assert 0.05 <= a <= 0.3 and a != b


def test_ring_layouts_parallel_by_default_great_circles_on_request():
    default = SCENES["freefall"].plan(8, seed=3, labels=["rings_3"])
    assert {o["appearance"]["ring_layout"] for o in default.truth["objects"]} == {"parallel"}
    assert all(o.row[R.P_RING_GREAT] == 0.0 for o in default.objects)
    great = SCENES["freefall"].plan(8, seed=3, labels=["rings_3"], great_circle_share=1.0, meridian_jitter_deg=0.0)
    for o in great.truth["objects"]:
        ap = o["appearance"]
        assert ap["ring_layout"] == "great_circles" and ap["ring_centres"] == [0.0, 0.0, 0.0]
        axes = np.asarray(ap["ring_axes"])
        pole = np.asarray(ap["ring_axis"])
        np.testing.assert_allclose(np.linalg.norm(axes, axis=1), 1.0, atol=1e-5)
        np.testing.assert_allclose(axes @ pole, 0.0, atol=1e-5)  # meridians: every axis is perpendicular to the pole
        # evenly spaced: 60 degrees between neighbouring meridians
        cos = np.abs([axes[0] @ axes[1], axes[1] @ axes[2], axes[0] @ axes[2]])
        np.testing.assert_allclose(cos, 0.5, atol=1e-4)
    mixed = SCENES["freefall"].plan(40, seed=3, great_circle_share=0.5)
    layouts = [o["appearance"]["ring_layout"] for o in mixed.truth["objects"]]
    assert 5 < layouts.count("great_circles") < 35


def test_labels_subset_and_unbalanced_draws():
    plan = SCENES["freefall"].plan(12, seed=5, labels=["rings_2"])
    assert {o["label"] for o in plan.truth["objects"]} == {"rings_2"}
    assert all(o["appearance"]["rings"] == 2 for o in plan.truth["objects"])
    plan = SCENES["conveyor"].plan(10, seed=5, balanced=False)
    assert len(plan.truth["objects"]) == 10


def test_explicit_hot_pixels_and_sensor_size():
    rec = simulate("freefall", objects=0, seed=1, hot_pixels=[(3, 4, 250.0)], width=640, height=480)
    assert rec.truth["hot_pixels"] == [[3, 4, 250.0]]
    assert rec.truth["sensor"] == [640, 480]
    with pytest.raises(ConfigError):
        simulate("conveyor", objects=1, width=80, height=60)


def test_cli_values():
    assert parse_cli_value("3") == 3.0
    assert parse_cli_value("10,35") == [10.0, 35.0]
    assert parse_cli_value("false") is False
    assert parse_cli_value("white,borlotti") == ["white", "borlotti"]


def test_one_label_per_object_gives_that_multiset():
    wanted = ["rings_3", "rings_0", "rings_3", "rings_1", "rings_3"]
    plan = SCENES["freefall"].plan(5, seed=6, labels=wanted)
    assert sorted(o["label"] for o in plan.truth["objects"]) == sorted(wanted)


def _belt_layout(plan):
    """(belt position px, centre row, bounding radius, angle) of each bean of a crowded conveyor plan."""
    from evsort.datasets.synthetic import render as R

    v = plan.belt["speed_px_s"] / 1e6
    lead = plan.resolved["lead_in_us"]
    return [((o.row[R.P_T0] - lead) * v, o.row[R.P_Y0], o.row[R.P_RADIUS]) for o in plan.objects]


def test_crowded_belt_keeps_its_density_and_the_gap_between_beans():
    plan = SCENES["conveyor"].plan(40, 4, beans_per_m=40, contact=False, min_gap_px=8.0)
    beans = _belt_layout(plan)
    u = np.sort([b[0] for b in beans])
    # a Poisson stream of 40 per metre (4000 px/m: 100 px apart on average), thinned only by the gaps
    assert 100 * 0.6 < np.mean(np.diff(u)) < 100 * 2.5
    # several beans side by side: some pairs are closer along the belt than one bean is long
    assert np.sum(np.diff(u) < 40) >= 3
    for i, (ua, ya, ra) in enumerate(beans):
        for ub, yb, rb in beans[i + 1 :]:
            assert math.hypot(ua - ub, ya - yb) >= ra + rb + 8.0 - 0.01  # entry times are whole µs (0.0044 px)


def test_crowded_belt_with_contact_lets_beans_touch_without_overlapping():
    from evsort.datasets.synthetic.scenes import _bean_reach

    plan = SCENES["conveyor"].plan(40, 4, beans_per_m=60, contact=True)
    beans = [(u, y, r, o.truth["appearance"], math.radians(o.truth["motion"]["angle_deg"]))
             for (u, y, r), o in zip(_belt_layout(plan), plan.objects)]
    closest = np.inf
    for i, (ua, ya, _, aa, anga) in enumerate(beans):
        for ub, yb, _, ab, angb in beans[i + 1 :]:
            d = math.hypot(ua - ub, ya - yb)
            direction = math.atan2(yb - ya, -(ub - ua))  # image x runs against the belt position
            reach = _bean_reach(aa["length_px"] / 2, aa["width_px"] / 2, anga, direction) + _bean_reach(
                ab["length_px"] / 2, ab["width_px"] / 2, angb, direction + math.pi
            )
            assert d >= reach - 0.6  # placed half a pixel at a time
            closest = min(closest, d - reach)
    assert closest < 1.0  # some beans touch
