"""SortingSimulator: outcomes, yield, purity and eject-time error from rows built on the truth's own motion."""

import pytest

from evsort.datasets import demo
from evsort.inspection.errors import ConfigError
from evsort.inspection.sorting import EjectionLine, extrapolate, predict_crossing
from evsort.inspection.sorting_sim import SortingSimulator, load_truth, true_state

LINE = EjectionLine((446.0, 0.0), (446.0, 260.0))


def _row(obj, label, decision, cross_shift_us=0.0):
    st = true_state(obj)
    t = sum(obj["t_fully_visible_us"]) / 2
    x, y = extrapolate(st, t)
    c = predict_crossing(st, LINE)
    return {
        "object_id": obj["id"] + 100,
        "state_t_us": t,
        "x_px": x + 1.0,
        "y_px": y,
        "label": label,
        "decision": decision,
        "cross_t_us": c.t_us + cross_shift_us,
    }


def test_outcomes_against_the_conveyor_truth():
    truth = load_truth(demo.truth_path("conveyor"))
    objs = truth["objects"]
    assert [o["label"] for o in objs] == ["borlotti", "borlotti", "white", "white", "white", "borlotti"]
    rows = [
        _row(objs[0], "borlotti", "eject", 100.0),  # correct
        _row(objs[1], "borlotti", "late", -200.0),  # late: passes, so a borlotti missed
        _row(objs[2], "borlotti", "eject"),  # wrongly ejected
        _row(objs[3], "white", "pass"),  # correct
        _row(objs[4], None, "unsure"),  # third bin
        # objs[5] never decided: missed
        {"object_id": 99, "state_t_us": 1000.0, "x_px": 5.0, "y_px": 250.0, "label": "white", "decision": "pass"},
    ]
    s = SortingSimulator(truth, LINE, ["borlotti"]).score(rows)
    assert (s.truth_objects, s.decided, s.matched, s.spurious) == (6, 6, 5, 1)
    assert (s.correct, s.wrongly_ejected, s.missed, s.late, s.unsure) == (2, 1, 2, 1, 1)
    assert s.per_class["borlotti"]["yield"] == pytest.approx(1 / 3)
    assert s.per_class["white"]["yield"] == pytest.approx(1 / 3)
    assert s.per_class["borlotti"]["purity"] == pytest.approx(2 / 3)  # labelled borlotti: 2 of 3 are
    assert s.bin_purity == {"eject": 0.5, "pass": pytest.approx(1 / 3)}  # pass bin: late + undecided borlotti, 1 white
    assert s.confusion["white"] == {"borlotti": 1, "white": 1, "None": 1}
    assert s.eject_time_error_us["n"] == 5
    assert s.eject_time_error_us["abs_max"] == pytest.approx(200.0, abs=1e-6)
    assert [p["outcome"] for p in s.per_object] == [
        "correct",
        "missed",
        "wrongly_ejected",
        "correct",
        "unsure",
        "missed",
    ]


def test_true_crossing_follows_the_ballistic_motion():
    truth = load_truth(demo.truth_path("freefall"))
    line = EjectionLine((0.0, 360.0), (346.0, 360.0))
    sim = SortingSimulator(truth, line, [])
    o = truth["objects"][0]
    m = o["motion"]
    t = sim.true_crossing_us(0)
    tau = (t - m["t0_us"]) / 1e6
    assert m["p0_px"][1] + m["v0_px_s"][1] * tau + 0.5 * m["a_px_s2"][1] * tau**2 == pytest.approx(360.0)


def test_bad_truth_file(tmp_path):
    p = tmp_path / "t.json"
    p.write_text("{}")
    with pytest.raises(ConfigError, match="not a simulator truth file"):
        load_truth(p)
    with pytest.raises(ConfigError, match="cannot read"):
        load_truth(tmp_path / "missing.json")


def test_a_correction_record_replaces_its_object_and_the_first_error_is_kept_beside():
    truth = load_truth(demo.truth_path("conveyor"))
    obj = truth["objects"][0]
    first = _row(obj, "borlotti", "eject", 400.0) | {"revision": 0, "recording": "r"}
    first["cross_t0_us"] = first["cross_t_us"]
    revised = _row(obj, "borlotti", "eject", -50.0) | {"revision": 1, "recording": "r"}
    revised["cross_t0_us"] = first["cross_t_us"]
    s = SortingSimulator(truth, LINE, ["borlotti"]).score([first, revised])
    assert (s.decided, s.matched, s.revised) == (1, 1, 1) and s.per_object[0]["outcome"] == "correct"
    assert s.eject_time_error_us["abs_max"] == pytest.approx(50.0, abs=1e-6)
    assert s.first_eject_time_error_us["abs_max"] == pytest.approx(400.0, abs=1e-6)
