"""Trained classifier models: the model file, loading it, and the classifier interface.

Model file (format version 1)
-----------------------------
One ``.safetensors`` file per model. The tensors are the model's weights (for a
linear SVM its coefficient matrix and intercepts); the safetensors header's
``__metadata__`` holds one entry, ``evsort_model``, a JSON object:

``format``            ``"evsort.model"``
``format_version``    1
``method``            the classifier stage that reads the file (``hats_svm``, ``resnet18``, ...)
``classes``           class names, in the order of the model's outputs
``input``             what the model eats: ``roi_size``, ``window`` (``{"kind": "cbw"|"random"|"full", ...}``),
                      ``representation`` and its ``params``, ``shape`` of one input
``hyper``             the method's architecture parameters (layer sizes, ...)
``dataset``           the training data: path, fingerprint, sample counts
``training``          command, seed, split, epochs run, training time
``metrics``           validation / test accuracy measured when training
``evsort_version``    the version that wrote it

Reading never executes code from the file: safetensors holds plain arrays and
the metadata is JSON. A file that is not a model, or a model of another format
version, raises :class:`~evsort.inspection.errors.FormatError` (one line, exit 2).

No torch here: the file is read with safetensors' numpy API; the methods that
run on torch import it themselves when a model is built.
"""

from __future__ import annotations

import json
import os
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import ConfigError, FormatError, PluginError
from .objects import Decision, ObjectSample

__all__ = [
    "MODEL_FORMAT",
    "MODEL_FORMAT_VERSION",
    "Classifier",
    "ModelFile",
    "load_model",
    "read_model_file",
    "write_model_file",
]

MODEL_FORMAT = "evsort.model"
MODEL_FORMAT_VERSION = 1
_META_KEY = "evsort_model"
#: A safetensors header longer than this is not a model of ours (the header is JSON text of the tensor table).
_MAX_HEADER = 64 << 20


@dataclass
class ModelFile:
    """A model file's contents: its metadata (JSON object) and its weights (name → numpy array)."""

    metadata: dict
    tensors: dict[str, np.ndarray] = field(default_factory=dict)
    path: Path | None = None

    @property
    def method(self) -> str:
        return str(self.metadata["method"])

    @property
    def classes(self) -> list[str]:
        return [str(c) for c in self.metadata["classes"]]


def _json_default(o):
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, os.PathLike):
        return os.fspath(o)
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


def write_model_file(path, tensors: dict[str, np.ndarray], metadata: dict) -> Path:
    """Write weights and metadata as one safetensors file.

    ``metadata`` must hold at least ``method`` and ``classes``; ``format``,
    ``format_version`` and ``evsort_version`` are filled in.
    """
    from safetensors.numpy import save_file

    from . import __version__

    path = Path(path)
    if path.is_dir():
        raise FormatError(path, "is a directory; give a model file name")
    if not path.parent.exists():
        raise FormatError(path, f"output folder {path.parent} does not exist")
    for key in ("method", "classes"):
        if key not in metadata:
            raise ConfigError(f"model metadata lacks {key!r}")
    meta = dict(metadata)
    meta.update(format=MODEL_FORMAT, format_version=MODEL_FORMAT_VERSION)
    meta.setdefault("evsort_version", __version__)
    arrays = {str(k): np.ascontiguousarray(v) for k, v in tensors.items()}
    text = json.dumps(meta, sort_keys=True, default=_json_default)
    tmp = path.with_name(path.name + ".part")
    save_file(arrays, os.fspath(tmp), metadata={_META_KEY: text})
    os.replace(tmp, path)  # a crash while writing never leaves half a model under the real name
    return path


def _read_header(path: Path) -> dict:
    """The safetensors JSON header, checked enough to tell a model from any other file."""
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            head = f.read(8)
            if len(head) < 8:
                raise FormatError(path, "not an evsort model file (too short for a safetensors header)", offset=0)
            (n,) = struct.unpack("<Q", head)
            if n < 2 or n > _MAX_HEADER or 8 + n > size:
                raise FormatError(path, "not an evsort model file (no safetensors header)", offset=0)
            raw = f.read(n)
    except OSError as e:
        raise FormatError(path, f"cannot read: {e.strerror or e}") from None
    try:
        header = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise FormatError(path, "not an evsort model file (its safetensors header is not JSON)", offset=8) from None
    if not isinstance(header, dict):
        raise FormatError(path, "not an evsort model file (safetensors header is not an object)", offset=8)
    return header


def read_model_file(path, *, tensors: bool = True) -> ModelFile:
    """Read a model file; ``tensors=False`` reads only the metadata.

    Raises
    ------
    FormatError
        Missing file, not a safetensors file, a safetensors file without evsort
        metadata, another format version, broken metadata or weights.
    """
    path = Path(path)
    if not path.exists():
        raise FormatError(path, "no such model file")
    if path.is_dir():
        raise FormatError(path, "is a directory, not a model file")
    header = _read_header(path)
    extra = header.get("__metadata__") or {}
    text = extra.get(_META_KEY) if isinstance(extra, dict) else None
    if text is None:
        raise FormatError(path, "a safetensors file, but not an evsort model (no evsort_model metadata)")
    try:
        meta = json.loads(text)
    except json.JSONDecodeError as e:
        raise FormatError(path, f"evsort model metadata is not valid JSON: {e}") from None
    if not isinstance(meta, dict) or meta.get("format") != MODEL_FORMAT:
        raise FormatError(path, "a safetensors file, but not an evsort model (metadata format is not evsort.model)")
    version = meta.get("format_version")
    if version != MODEL_FORMAT_VERSION:
        raise FormatError(
            path, f"evsort model format version {version}; this evsort reads version {MODEL_FORMAT_VERSION}"
        )
    for key, kind in (("method", str), ("classes", list), ("input", dict)):
        if not isinstance(meta.get(key), kind):
            raise FormatError(path, f"evsort model metadata lacks {key!r} (or it is not a {kind.__name__})")
    arrays: dict[str, np.ndarray] = {}
    if tensors:
        from safetensors import SafetensorError
        from safetensors.numpy import load_file

        try:
            arrays = load_file(os.fspath(path))
        except (SafetensorError, OSError, ValueError) as e:
            raise FormatError(path, f"broken model weights: {e}") from None
    return ModelFile(meta, arrays, path)


class Classifier:
    """A trained model that classifies object samples.

    Subclasses (one per method, in ``plugins/``) implement :meth:`scores` and
    :meth:`to_model_file`; everything else is shared.

    Parameters
    ----------
    model_file : ModelFile
        The metadata and weights.
    """

    def __init__(self, model_file: ModelFile):
        self.model_file = model_file
        self.metadata = model_file.metadata
        self.classes: list[str] = model_file.classes
        self.input_spec: dict = dict(self.metadata.get("input", {}))

    @property
    def method(self) -> str:
        return str(self.metadata["method"])

    @property
    def roi_size(self) -> int | None:
        roi = self.input_spec.get("roi_size")
        return None if roi is None else int(roi)

    # the part each method implements -------------------------------------------------------
    def scores(self, samples: Sequence[ObjectSample]) -> np.ndarray:
        """Per-class scores, shape ``(n, n_classes)``, rows summing to 1 (class probabilities or normalised margins)."""
        raise NotImplementedError

    # shared -------------------------------------------------------------------------------
    def check_sample(self, sample: ObjectSample) -> None:
        """Refuse a sample the model was not trained for (another ROI size)."""
        roi = self.roi_size
        if roi is not None and int(sample.roi_size) != roi:
            raise ConfigError(
                f"model {self.method} ({self._where()}) was trained on ROI {roi}x{roi}, "
                f"object {sample.object_id} has ROI {sample.roi_size}x{sample.roi_size}"
            )

    def _where(self) -> str:
        p = self.model_file.path
        return os.fspath(p) if p is not None else "in memory"

    def predict(self, samples: Sequence[ObjectSample]) -> tuple[np.ndarray, np.ndarray]:
        """Class index and confidence (the winning score) of each sample."""
        s = self.predict_scores(samples)
        if s.shape[0] == 0:
            return np.empty(0, np.int64), np.empty(0, np.float64)
        labels = np.argmax(s, axis=1).astype(np.int64)
        return labels, s[np.arange(s.shape[0]), labels].astype(np.float64)

    def predict_scores(self, samples: Sequence[ObjectSample]) -> np.ndarray:
        """:meth:`scores` after checking every sample."""
        samples = list(samples)
        for s in samples:
            self.check_sample(s)
        if not samples:
            return np.empty((0, len(self.classes)))
        return np.asarray(self.scores(samples), dtype=np.float64)

    def decide(self, sample: ObjectSample, *, unsure_below: float = 0.0) -> Decision:
        """The :class:`Decision` for one sample; label ``None`` when the confidence is below ``unsure_below``."""
        s = self.predict_scores([sample])[0]
        k = int(np.argmax(s))
        conf = float(s[k])
        label = self.classes[k] if conf >= unsure_below else None
        return Decision(
            object_id=sample.object_id,
            label=label,
            confidence=conf,
            scores={c: float(v) for c, v in zip(self.classes, s)},
            t_decision_us=int(sample.t_end_us),
            source=sample.source,
            extra={"method": self.method},
        )

    def to_model_file(self) -> ModelFile:
        """The weights and metadata to save."""
        return self.model_file

    def save(self, path) -> Path:
        mf = self.to_model_file()
        return write_model_file(path, mf.tensors, mf.metadata)


def load_model(path) -> Classifier:
    """Load a model file into the classifier of its method.

    The method names a classifier stage in the stage registry; its class
    provides ``load_classifier(model_file) -> Classifier``.

    Raises
    ------
    FormatError
        Not a model file, or a model of another format version.
    PluginError
        The method is not installed (e.g. a model of a plugin that is missing).
    """
    from .registry import registry
    from .stages import StageKind

    mf = read_model_file(path)
    try:
        cls = registry.get(mf.method)
    except PluginError as e:
        raise PluginError(f"{mf.path}: model of method {mf.method!r}, which cannot be loaded: {e}") from None
    loader = getattr(cls, "load_classifier", None)
    if cls.kind is not StageKind.CLASSIFIER or loader is None:
        raise FormatError(mf.path, f"method {mf.method!r} is not a classifier stage that loads models")
    try:
        return loader(mf)
    except (KeyError, ValueError, TypeError) as e:
        raise FormatError(mf.path, f"{mf.method} model does not fit its method: {type(e).__name__}: {e}") from None
