"""The model file: safetensors weights + JSON metadata, read without executing anything."""

from __future__ import annotations

import json
import struct
import subprocess
import sys

import numpy as np
import pytest

from evsort.inspection.errors import FormatError, PluginError
from evsort.inspection.models import (
    MODEL_FORMAT_VERSION,
    load_model,
    read_model_file,
    write_model_file,
)

META = {
    "method": "hats_svm",
    "classes": ["a", "b"],
    "input": {"roi_size": 16, "representation": "histogram", "params": {}, "window": {"kind": "full"}},
}


def test_round_trip_keeps_weights_and_metadata(tmp_path):
    w = np.arange(12, dtype=np.float32).reshape(3, 4)
    p = write_model_file(
        tmp_path / "m.safetensors", {"w": w, "b": np.array([1, 2], np.int64)}, {**META, "metrics": {"acc": 0.5}}
    )
    mf = read_model_file(p)
    assert mf.method == "hats_svm" and mf.classes == ["a", "b"]
    assert mf.metadata["metrics"] == {"acc": 0.5}
    assert mf.metadata["format_version"] == MODEL_FORMAT_VERSION and mf.metadata["evsort_version"]
    assert mf.tensors["w"].dtype == np.float32 and np.array_equal(mf.tensors["w"], w)
    assert np.array_equal(mf.tensors["b"], [1, 2])
    assert read_model_file(p, tensors=False).tensors == {}
    assert not (tmp_path / "m.safetensors.part").exists()


def _safetensors_with(tmp_path, meta: dict | None) -> str:
    from safetensors.numpy import save_file

    p = tmp_path / "x.safetensors"
    save_file({"w": np.zeros(2, np.float32)}, str(p), metadata=meta)
    return p


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda d: d / "missing.safetensors", "no such model file"),
        (lambda d: d, "is a directory"),
        (lambda d: (d / "short.bin").write_bytes(b"abc") and d / "short.bin", "too short"),
        (
            lambda d: (d / "rand.bin").write_bytes(np.random.default_rng(0).bytes(4096)) and d / "rand.bin",
            "no safetensors header",
        ),
        (lambda d: (d / "j.bin").write_bytes(struct.pack("<Q", 4) + b"\xff\xfe{}") and d / "j.bin", "not JSON"),
        (lambda d: _safetensors_with(d, None), "no evsort_model metadata"),
        (lambda d: _safetensors_with(d, {"evsort_model": "{not json"}), "not valid JSON"),
        (lambda d: _safetensors_with(d, {"evsort_model": json.dumps({"format": "other"})}), "not an evsort model"),
        (
            lambda d: _safetensors_with(
                d, {"evsort_model": json.dumps({**META, "format": "evsort.model", "format_version": 99})}
            ),
            "format version 99",
        ),
        (
            lambda d: _safetensors_with(
                d, {"evsort_model": json.dumps({"format": "evsort.model", "format_version": 1, "classes": []})}
            ),
            "lacks 'method'",
        ),
    ],
)
def test_foreign_or_broken_files_give_one_clear_error(tmp_path, make, message):
    path = make(tmp_path)
    with pytest.raises(FormatError) as err:
        read_model_file(path)
    assert message in str(err.value) and "\n" not in str(err.value)
    assert err.value.exit_code == 2


def test_load_model_of_an_unknown_method_names_it(tmp_path):
    p = write_model_file(tmp_path / "m.safetensors", {}, {**META, "method": "no_such_method"})
    with pytest.raises(PluginError, match="no_such_method"):
        load_model(p)


def test_engine_does_not_import_torch():
    code = "import sys, evsort.inspection.models, evsort.inspection.registry; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False)
    assert out.stdout.strip() == "False", out.stderr
