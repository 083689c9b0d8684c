"""``python -m evsort.app.demo_models``: training samples from the scene preset's own tracker."""

import json

import pytest


@pytest.mark.slow
def test_tracker_samples_train_a_model_on_the_presets_placement(tmp_path):
    from evsort.app.demo_models import BATCH_OBJECTS, SPARE_BATCHES, train_demo_models
    from evsort.datasets.objects_h5 import ObjectDataset
    from evsort.inspection.models import load_model

    reports = train_demo_models(per_class=1, seed=3, work=tmp_path / "work", scenes=("conveyor",),
                                out_dir=tmp_path / "models")
    model = tmp_path / "models" / "beans_hats_svm.safetensors"
    assert reports["conveyor"]["model"] == str(model) and model.exists()
    # one recording for 2 samples, plus the spare: each of 20 objects, tracked with the conveyor preset
    recs = sorted((tmp_path / "work" / "conveyor_tracked_1_3").glob("*.aedat4"))
    assert len(recs) == 1 + SPARE_BATCHES
    with ObjectDataset(tmp_path / "work" / "beans_1_tracked.h5") as ds:
        assert BATCH_OBJECTS <= len(ds) <= len(recs) * BATCH_OBJECTS
        assert ds.generator["tool"] == "evsort dataset extract" and ds.generator["config"] == "conveyor"
        assert set(ds.class_names) == {"white", "borlotti"}
    clf = load_model(model)
    assert clf.one_object is not None  # the demo's one-object HATS + SVM path takes it
    assert "--samples tracker" in json.dumps(clf.metadata["training"])
