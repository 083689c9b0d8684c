"""The one-object HATS + SVM path gives the general path's numbers bit for bit, and leaves it the samples it does not
cover."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from evsort.inspection.events import Events
from evsort.inspection.models import ModelFile, load_model
from evsort.inspection.objects import ObjectSample
from evsort.plugins.classifiers import _hats_svm, inputs
from evsort.plugins.classifiers.methods import SvmClassifier
from evsort.plugins.representations import hats, hats_image

ROI = 24


def _sample(rng, n: int, *, t0: int = 10_000, duration: int = 9_000, visible: bool = True, oid: int = 1):
    t = np.sort(rng.integers(t0, t0 + duration, n)).astype(np.int64)
    x = rng.integers(0, ROI, n).astype(np.uint16)
    y = rng.integers(0, ROI, n).astype(np.uint16)
    p = rng.integers(0, 2, n).astype(np.int8)
    span = (t0 + int(rng.integers(0, 2000)), t0 + duration - int(rng.integers(0, 2000))) if visible else None
    return ObjectSample(oid, ROI, Events(t, x, y, p, ROI, ROI), int(t[0]), int(t[-1]), np.empty((0, 5)),
                        fully_visible_us=span, source="rec")


def _classifier(rng, spec: dict, n_classes: int = 3) -> SvmClassifier:
    features = int(np.prod(inputs.input_shape(spec)))
    coef = rng.normal(0, 1, (n_classes, features)).astype(np.float32)
    intercept = rng.normal(0, 1, n_classes).astype(np.float32)
    meta = {"method": "hats_svm", "classes": [f"c{k}" for k in range(n_classes)], "input": spec}
    return SvmClassifier(ModelFile(meta, {"coef": coef, "intercept": intercept}))


def _general_margins(clf: SvmClassifier, sample: ObjectSample) -> np.ndarray:
    fast, clf.one_object = clf.one_object, None
    try:
        return clf.margins([sample])
    finally:
        clf.one_object = fast


@pytest.mark.parametrize("params,length_us", [({}, 2500), ({"tau_us": 300.0}, 1500), ({"cell_size": 4}, 800),
                                              ({"rho": 0, "cell_size": 2}, 2500)])
def test_margins_and_window_equal_the_general_path(params, length_us):
    rng = np.random.default_rng(len(params) * 7 + length_us)
    spec = inputs.default_spec(ROI, "hats", "cbw", length_us=length_us, params=params)
    clf = _classifier(rng, spec)
    assert clf.one_object is not None
    for k in range(40):
        # short spans (one window position), samples without a fully-visible span, dense and sparse ones
        s = _sample(rng, int(rng.integers(1, 3000)), duration=int(rng.integers(1, 12_000)), visible=k % 3 != 0, oid=k)
        window = clf.one_object._window(s)
        assert window == inputs.window_span(s, spec["window"])
        got = clf.margins([s])
        want = _general_margins(clf, s)
        assert got.dtype == want.dtype == np.float64
        assert got.tobytes() == want.tobytes()
        # and the general path is what its definition says: HATS of the CBW window in the image layout, then x·Wᵀ + b
        ev = s.events.time_slice(*window)
        image = hats_image(hats(ev, cell_size=int(params.get("cell_size", 3)), rho=int(params.get("rho", 1)),
                                tau_us=float(params.get("tau_us", 1000.0))), ROI, ROI, int(params.get("cell_size", 3)))
        x = image.reshape(1, -1).astype(np.float64)
        np.testing.assert_allclose(got, x @ clf.coef.T + clf.intercept, rtol=1e-12, atol=1e-9)


def test_decisions_equal_the_general_path():
    rng = np.random.default_rng(5)
    clf = _classifier(rng, inputs.default_spec(ROI, "hats", "cbw", length_us=2000))
    for k in range(20):
        s = _sample(rng, int(rng.integers(50, 2000)), oid=k)
        fast = clf.decide(s, unsure_below=0.5)
        path, clf.one_object = clf.one_object, None
        general = clf.decide(s, unsure_below=0.5)
        clf.one_object = path
        assert dataclasses.asdict(fast) == dataclasses.asdict(general)


def test_samples_it_does_not_cover_go_the_general_path():
    rng = np.random.default_rng(2)
    clf = _classifier(rng, inputs.default_spec(ROI, "hats", "cbw", length_us=2000))
    path = clf.one_object
    empty = ObjectSample(1, ROI, Events.empty(ROI, ROI), 0, 10, np.empty((0, 5)))
    assert path.sample_margins(empty) is None
    assert clf.margins([empty]).tobytes() == _general_margins(clf, empty).tobytes()
    reused = _sample(rng, 500)
    reused.window_us = (11_000, 13_000)
    reused.features["window_spec"] = {"spec": {"kind": "cbw", "length_us": 2000}, "window_us": [11_000, 13_000]}
    assert path.sample_margins(reused) is None
    wide = _sample(rng, 500)
    wide.events = wide.events.with_sensor(ROI + 1, ROI)
    assert path.sample_margins(wide) is None


@pytest.mark.parametrize("spec", [
    inputs.default_spec(ROI, "hats", "random", length_us=2000),
    inputs.default_spec(ROI, "hats", "full"),
    inputs.default_spec(ROI, "histogram", "cbw", length_us=2000),
    {**inputs.default_spec(ROI, "hats", "cbw"), "window": {"kind": "cbw", "length_us": 2000, "intervals": 2}},
])
def test_other_specs_have_no_one_object_path(spec):
    assert _classifier(np.random.default_rng(0), spec).one_object is None


def test_a_spec_that_does_not_fit_the_weights_has_no_one_object_path():
    spec = inputs.default_spec(ROI, "hats", "cbw")
    coef = np.zeros((2, 10), np.float32)
    assert _hats_svm.HatsSvmPath.for_spec(spec, coef, np.zeros(2, np.float32)) is None


def test_the_demo_recordings_decide_the_same_on_both_paths(monkeypatch):
    from evsort.datasets import demo
    from evsort.inspection.batch import prepare_pipeline
    from evsort.inspection.io import open_recording
    from evsort.inspection.runner import Runner

    def decisions(scene: str) -> list[dict]:
        out = []
        with open_recording(demo.path(scene)) as r:
            for res in Runner(prepare_pipeline(scene, (), demo.model_path(scene))).run(r):
                for d in [*res.decisions, *res.revisions]:
                    row = dataclasses.asdict(d)
                    row.pop("processing_latency_us")  # wall clock
                    out.append(row)
        return out

    for scene in demo.names():
        assert load_model(demo.model_path(scene)).one_object is not None  # the demo models take the path
        one_object = decisions(scene)
        with monkeypatch.context() as m:
            m.setattr(_hats_svm.HatsSvmPath, "for_spec", classmethod(lambda cls, *args: None))
            general = decisions(scene)
        assert one_object and repr(one_object) == repr(general)


def test_a_carried_contrast_curve_gives_the_same_margins_and_is_what_chooses_the_window():
    from evsort.plugins.windows import contrast_curve, sample_span
    from evsort.plugins.windows.incremental import CONTRAST_CURVE_KEY, ContrastCurve

    rng = np.random.default_rng(12)
    spec = inputs.default_spec(ROI, "hats", "cbw", length_us=1500)
    clf = _classifier(rng, spec)
    for k in range(30):
        s = _sample(rng, int(rng.integers(100, 3000)), duration=int(rng.integers(2000, 12_000)), oid=k)
        want = clf.margins([s])
        span = sample_span(s)
        _, counts = contrast_curve(s.events, span, window_us=1500, rho=1, step_us=50)
        s.features[CONTRAST_CURVE_KEY] = ContrastCurve(span[0], 1500, 1, 50, counts)
        assert clf.margins([s]).tobytes() == want.tobytes()
        # a curve whose best window lies elsewhere moves the window there: the path reads the carried curve
        planted = np.zeros_like(counts)
        planted[-1] = 1
        s.features[CONTRAST_CURVE_KEY] = ContrastCurve(span[0], 1500, 1, 50, planted)
        t0 = span[0] + 50 * (len(counts) - 1)
        assert clf.one_object._window(s) == (t0, t0 + 1500)
        # a curve of another span or window length is not used
        for other in (ContrastCurve(span[0] + 50, 1500, 1, 50, planted), ContrastCurve(span[0], 2500, 1, 50, planted)):
            s.features[CONTRAST_CURVE_KEY] = other
            assert clf.one_object._window(s) == inputs.window_span(s, spec["window"])


def test_the_best_window_is_numpys_argmax_with_ties_to_the_first():
    from evsort.plugins.classifiers._hats_svm import best_window_kernel

    window = np.zeros(2, np.int64)
    counts = np.array([3, 7, 7, 1, 9, 9, 0], np.int64)
    for n in (1, 3, 7):
        t0 = best_window_kernel(counts, n, 1000, 250, 1500, window)
        assert t0 == 1000 + 250 * int(counts[:n].argmax())
        assert tuple(window) == (t0, t0 + 1500)
    assert best_window_kernel(counts, 7, 1000, 250, 1500, window) == 2000  # the first of the two 9s


def test_features_of_empty_and_filled_cells_are_the_normalised_surfaces_and_leave_the_buffers_zeroed():
    from evsort.plugins.classifiers._hats_svm import hats_features_kernel

    rng = np.random.default_rng(0)
    cells_across, cells_down, s = 3, 2, 3
    hist = rng.random((cells_across * cells_down, 2, s, s)) * 10
    counts = rng.integers(0, 4, (cells_across * cells_down, 2)).astype(np.int64)
    hist[counts == 0] = 0.0  # a cell and polarity without events has no surface
    expected = (hist / np.maximum(1, counts)[:, :, None, None]).astype(np.float32).astype(np.float64)
    # the image layout: (polarity, cell row · S + a, cell column · S + b)
    image = expected.reshape(cells_down, cells_across, 2, s, s).transpose(2, 0, 3, 1, 4).reshape(-1)
    out = np.full(image.shape[0], 5.0)
    hats_features_kernel(hist, counts, cells_across, cells_down, out)
    assert out.tobytes() == image.tobytes()
    assert not hist.any() and not counts.any()
