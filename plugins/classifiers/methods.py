"""The classifier methods: how each is trained from a data set and how its model file becomes a classifier.

=================  =====================================  ===========================  =========
method             model                                  input (default)              window
=================  =====================================  ===========================  =========
``hats_svm``       linear SVM (scikit-learn), numpy        HATS                         CBW
``resnet18``       ResNet-18 (plain torch)                 any image representation     CBW
``matrixlstm``     shared per-pixel LSTM → ResNet-18       the events                   full
``snn_spa``        Gabor → LIF → output, SPA learning      spike tensor                 CBW
``snn_surrogate``  conv LIF SNN, surrogate gradients       spike tensor                 CBW
``cnn_recency``    compact CNN, sequence-level voting      recency images               full, cut in frames
=================  =====================================  ===========================  =========
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence

import numpy as np

from evsort.inspection.errors import ConfigError
from evsort.inspection.models import Classifier, ModelFile
from evsort.inspection.objects import ObjectSample

from . import inputs
from .training import FitResult, Split, TrainOptions, augment_square, fit_torch


def require_torch():
    """torch, or one clear error where it is not installed (the desktop bundle and installs without ``[ml]``)."""
    try:
        import torch
    except ImportError as exc:
        raise ConfigError(
            f"this model needs torch, which is not installed here ({exc}); install evsort's [ml] extra "
            "(the desktop bundle ships without it: use a HATS + SVM model there)"
        ) from None
    return torch

__all__ = ["METHODS", "Method", "get_method", "softmax"]


def softmax(z: np.ndarray) -> np.ndarray:
    z = z - z.max(axis=1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=1, keepdims=True)


def _samples(ds, indices: np.ndarray) -> list[ObjectSample]:
    return list(ds.subset(indices)) if len(indices) else []


def _spec(options: TrainOptions, roi: int, representation: str, window: str, params: dict | None = None) -> dict:
    rep = options.representation or representation
    win = options.window or window
    merged = dict(params or {}) if rep == representation else {}
    merged.update(options.repr_params)
    return inputs.default_spec(roi, rep, win, length_us=options.window_length_us, params=merged, seed=options.seed)


class Method:
    """One classifier method: defaults, training, loading."""

    name = ""
    representation: str | None = None
    window = "cbw"
    network = ""

    def spec(self, options: TrainOptions, roi: int) -> dict:
        return _spec(options, roi, self.representation or "histogram", self.window)

    def train(self, ds, split: Split, options: TrainOptions) -> tuple[Classifier, dict]:
        raise NotImplementedError

    def load(self, mf: ModelFile) -> Classifier:
        raise NotImplementedError


# --------------------------------------------------------------------------------------------
# linear SVM on HATS


class SvmClassifier(Classifier):
    """Linear one-vs-rest SVM: margins ``x·Wᵀ + b`` of the flattened representation; scores are their softmax."""

    def __init__(self, mf: ModelFile):
        super().__init__(mf)
        self.coef = np.asarray(mf.tensors["coef"], np.float64)
        self.intercept = np.asarray(mf.tensors["intercept"], np.float64)
        if self.coef.shape[0] != len(self.classes) or self.intercept.shape != (len(self.classes),):
            raise ValueError(
                f"SVM weights {self.coef.shape} / {self.intercept.shape} do not match {len(self.classes)} classes"
            )
        from ._hats_svm import HatsSvmPath

        #: one object at a time (a sorter's call) on buffers set up once; None: the spec is not CBW + HATS
        self.one_object = HatsSvmPath.for_spec(self.input_spec, self.coef, self.intercept)

    def margins(self, samples: Sequence[ObjectSample]) -> np.ndarray:
        if len(samples) == 1 and self.one_object is not None:
            m = self.one_object.sample_margins(samples[0])
            if m is not None:
                return m
        x = inputs.make_inputs(samples, self.input_spec).reshape(len(samples), -1).astype(np.float64)
        if x.shape[1] != self.coef.shape[1]:
            raise ConfigError(
                f"model {self.method}: input has {x.shape[1]} features, the SVM was trained on {self.coef.shape[1]}"
            )
        return x @ self.coef.T + self.intercept

    def scores(self, samples):
        return softmax(self.margins(samples))


class HatsSvm(Method):
    name = "hats_svm"
    representation = "hats"

    def train(self, ds, split, options):
        from sklearn.svm import LinearSVC

        spec = self.spec(options, ds.roi_size)
        idx = np.concatenate([split.train, split.val])  # an SVM needs no validation part: it has no epochs
        if options.max_train:
            idx = idx[: options.max_train]
        t0 = time.perf_counter()
        x = inputs.make_inputs(_samples(ds, idx), spec).reshape(len(idx), -1).astype(np.float64)
        y = ds.labels[idx]
        C = float(options.hyper.get("C", 1.0))
        svm = LinearSVC(C=C, dual="auto", max_iter=int(options.hyper.get("max_iter", 5000)), random_state=options.seed)
        # standardised features (HATS bins differ in scale by orders of magnitude); the scaling is folded into the
        # weights below, so inference stays one matrix product on the raw features
        mean = x.mean(axis=0)
        scale = x.std(axis=0)
        scale[scale == 0] = 1.0
        svm.fit((x - mean) / scale, y)
        n_classes = len(ds.class_names)
        coef = np.zeros((n_classes, x.shape[1]))
        intercept = np.zeros(n_classes)
        present = svm.classes_.astype(np.int64)
        if coef.shape[0] == 2 and svm.coef_.shape[0] == 1:
            coef[1], intercept[1] = svm.coef_[0], svm.intercept_[0]
            coef[0], intercept[0] = -svm.coef_[0], -svm.intercept_[0]
        else:
            coef[present], intercept[present] = svm.coef_, svm.intercept_
            missing = np.setdiff1d(np.arange(n_classes), present)
            intercept[missing] = -1e9  # a class absent from training is never predicted
        intercept = intercept - coef @ (mean / scale)
        coef = coef / scale
        meta = {
            "method": self.name,
            "classes": ds.class_names,
            "input": {**spec, "shape": list(inputs.input_shape(spec))},
            "hyper": {"C": C},
        }
        clf = SvmClassifier(
            ModelFile(meta, {"coef": coef.astype(np.float32), "intercept": intercept.astype(np.float32)})
        )
        return clf, {"seconds": time.perf_counter() - t0, "train_samples": len(idx)}

    def load(self, mf):
        return SvmClassifier(mf)


# --------------------------------------------------------------------------------------------
# torch networks


def _file_identity(path) -> tuple | None:
    """(resolved path, modification time, size) of a model file, None when there is none to stat."""
    if path is None:
        return None
    try:
        st = os.stat(path)
        return (os.path.realpath(path), st.st_mtime_ns, st.st_size)
    except OSError:
        return None


class TorchClassifier(Classifier):
    """A torch network over the spec's representation; scores are the softmax of its outputs."""

    network = ""

    def __init__(self, mf: ModelFile, net=None):
        super().__init__(mf)
        torch = require_torch()

        from .nets import build_network

        self.net = net if net is not None else build_network(self.network, mf.metadata["hyper"])
        if net is None:
            state = {k: torch.from_numpy(np.array(v)) for k, v in mf.tensors.items()}
            missing, unexpected = self.net.load_state_dict(state, strict=False)
            if missing or unexpected:
                raise ValueError(
                    f"weights do not fit the network: missing {list(missing)[:3]}, unexpected {list(unexpected)[:3]}"
                )
        self.net.eval()
        self._runner = None
        self._file_identity = _file_identity(mf.path) if net is None else None

    def runner_network(self):
        """The part of :attr:`net` that the inference runtime runs on :meth:`batch_input`'s arrays."""
        return self.net

    def runner_input_shape(self) -> tuple[int, ...]:
        """Shape of one of :meth:`batch_input`'s inputs, without the batch axis."""
        shape = self.input_spec.get("shape")
        return tuple(int(s) for s in shape) if shape else inputs.input_shape(self.input_spec)

    def runner(self):
        """The network as the inference runtime runs it (:func:`.runtime.make_runner`: onnxruntime where
        installed, else torch, batch norms folded), built once, and shared by later loads of the same unchanged
        model file (:func:`.runtime.cached_runner`); :attr:`net` stays as it is for training and saving."""
        if self._runner is None:
            from .runtime import cached_runner, make_runner

            key = None if self._file_identity is None else (*self._file_identity, type(self).__name__)
            self._runner = cached_runner(key, lambda: make_runner(self.runner_network(), self.runner_input_shape()))
        return self._runner

    def prepare(self) -> None:
        """Build the inference runtime now (the stage calls this at set-up, so the first object does not wait)."""
        self.runner()

    def batch_input(self, samples: Sequence[ObjectSample]) -> np.ndarray:
        return inputs.make_inputs(samples, self.input_spec)

    def scores(self, samples):
        return softmax(self.runner()(self.batch_input(samples)).astype(np.float64))

    def to_model_file(self) -> ModelFile:
        tensors = {k: v.detach().cpu().numpy() for k, v in self.net.state_dict().items()}
        return ModelFile(self.metadata, tensors, self.model_file.path)


def _fit_meta(res: FitResult) -> dict:
    return {
        "epochs_run": res.epochs_run,
        "best_epoch": res.best_epoch,
        "best_val_accuracy": res.best_val_accuracy,
        "interrupted": res.interrupted,
        "seconds": res.seconds,
        "history": res.history,
    }


class _ImageMethod(Method):
    """Train a torch network on precomputed ``(n, c, h, w)`` representations."""

    classifier: type[TorchClassifier] = TorchClassifier

    def hyper(self, options: TrainOptions, shape: tuple, n_classes: int, roi: int) -> dict:
        raise NotImplementedError

    def train(self, ds, split, options):
        torch = require_torch()

        from .nets import build_network

        spec = self.spec(options, ds.roi_size)
        tr = split.train[: options.max_train] if options.max_train else split.train
        t0 = time.perf_counter()
        k = votes(spec)
        make = vote_frames if k else inputs.make_inputs
        x_tr = make(_samples(ds, tr), spec)
        x_va = make(_samples(ds, split.val), spec)
        # a voting model learns from every frame, each carrying its object's class
        y_tr, y_va = np.repeat(ds.labels[tr], max(k, 1)), np.repeat(ds.labels[split.val], max(k, 1))
        prep = time.perf_counter() - t0
        shape = tuple(x_tr.shape[1:]) if len(tr) else inputs.input_shape(spec)
        hyper = self.hyper(options, shape, len(ds.class_names), ds.roi_size)
        torch.manual_seed(options.seed)  # the initial weights too: the same seed gives the same model
        net = build_network(self.network, hyper)

        def train_batch(idx, rng):
            x = x_tr[idx]
            if rng is not None and x.shape[-1] == x.shape[-2]:
                x = augment_square(x, rng)
            return torch.from_numpy(np.ascontiguousarray(x)), torch.from_numpy(y_tr[idx])

        def val_batch(idx):
            return torch.from_numpy(x_va[idx]), torch.from_numpy(y_va[idx])

        res = fit_torch(net, train_batch, y_tr, val_batch, len(y_va), options)
        meta = {"method": self.name, "classes": ds.class_names, "input": {**spec, "shape": list(shape)}, "hyper": hyper}
        clf = self.classifier(ModelFile(meta, {}), net=net)
        return clf, {**_fit_meta(res), "representation_seconds": prep, "train_samples": len(tr)}

    def load(self, mf):
        return self.classifier(mf)


class ResNetClassifier(TorchClassifier):
    network = "resnet18"


class ResNet18Method(_ImageMethod):
    name = "resnet18"
    representation = "hats"
    network = "resnet18"
    classifier = ResNetClassifier

    def hyper(self, options, shape, n_classes, roi):
        return {"in_channels": int(shape[0]), "num_classes": n_classes, "stem": options.hyper.get("stem", "imagenet")}


# --------------------------------------------------------------------------------------------
# compact CNN on recency images, sequence-level voting


def votes(spec: dict) -> int:
    """How many frames of each sample a voting model classifies (0: the model sees one input per sample)."""
    return int(spec.get("params", {}).get("frames", 0))


class VotingClassifier(TorchClassifier):
    """Classifies ``frames`` images spread over the object's visible span (:func:`vote_frames`) and averages their
    probabilities (the vote); a spec without ``frames`` is one input per sample, as :class:`TorchClassifier`.

    The confidence is the averaged probability of the winner; a stage given
    ``unsure_below`` rejects objects below it (seed 000's confidence threshold).
    """

    def frames_of(self, samples) -> np.ndarray:
        return vote_frames(samples, self.input_spec)

    def batch_input(self, samples) -> np.ndarray:
        return self.frames_of(samples) if votes(self.input_spec) else super().batch_input(samples)

    def scores(self, samples):
        k = votes(self.input_spec)
        s = super().scores(samples)
        return s.reshape(len(samples), k, -1).mean(axis=1) if k else s


class RecencyClassifier(VotingClassifier):
    network = "cnn_recency"


#: the voting parameters of a spec (the others go to each frame's representation)
VOTE_KEYS = ("frames", "frame", "frame_us")


def vote_frames(samples, spec) -> np.ndarray:
    """``(n * frames, c, h, w)``: each sample's visible span cut into ``frames`` equal parts, one image each.

    Spec parameters: ``frames`` (4); ``frame``, the representation of each part (``"recency"``, the default, with
    ``ts_us`` half a part unless given; or any of :data:`inputs.REPRESENTATIONS`, e.g. ``"histogram"`` or
    ``"spikes"``); ``frame_us``, when given, a window of that length at the middle of each part instead of the
    whole part (a rotating ball's stripes smear over a quarter of its span, but show in 2.5 ms). The other
    parameters go to the frame's representation.
    """
    params = dict(spec["params"])
    k = int(params.get("frames", 4))
    kind = str(params.get("frame", "recency"))
    length = params.get("frame_us")
    roi = int(spec["roi_size"])
    frame_params = {key: v for key, v in params.items() if key not in VOTE_KEYS}
    frame_spec = {"roi_size": roi, "representation": kind, "params": frame_params}
    shape = inputs.input_shape(frame_spec)
    out = np.zeros((len(samples) * k, *shape), np.float32)
    for i, s in enumerate(samples):
        ev = inputs.window_events(s, {"kind": "full"})
        if len(ev) == 0:
            continue
        edges = np.linspace(int(ev.t[0]), int(ev.t[-1]) + 1, k + 1).astype(np.int64)
        if kind == "recency":
            ts = params.get("ts_us") or max(1.0, float(edges[1] - edges[0]) / 2)
            frame_spec["params"] = {**frame_params, "ts_us": ts}
        for j in range(k):
            a, b = int(edges[j]), int(edges[j + 1])
            if length:
                mid = (a + b) // 2
                a, b = mid - int(length) // 2, mid - int(length) // 2 + int(length)
            out[i * k + j] = inputs.represent(ev.time_slice(a, b), s, frame_spec)
    return out


class SurrogateClassifier(VotingClassifier):
    network = "snn_surrogate"


class SnnSurrogate(_ImageMethod):
    name = "snn_surrogate"
    representation = "spikes"
    network = "snn_surrogate"
    classifier = SurrogateClassifier

    def spec(self, options, roi):
        """One CBW window's spike tensor (12 bins, 2 x 2 pooled); with ``--param frames=K``, K windows spread over the
        span, each classified and the K voted (:func:`vote_frames`; ``frame_us`` their length, default the window
        length, 2.5 ms for balls); with ``--param polarity=true``, OFF and ON spikes as two input channels."""
        spec = _spec(options, roi, "spikes", self.window, {"bins": 12, "pool": 2})
        if not votes(spec):
            return spec
        params = {"frame": "spikes", "frame_us": int(spec["window"].get("length_us", 2500)), **spec["params"]}
        return inputs.default_spec(roi, "spikes", "full", params=params)

    def hyper(self, options, shape, n_classes, roi):
        hyper = {
            "in_side": int(shape[-1]),
            "num_classes": n_classes,
            "channels": int(options.hyper.get("channels", 16)),
            "beta": float(options.hyper.get("beta", 0.9)),
            "norm": bool(options.hyper.get("norm", True)),
        }
        if options.repr_params.get("polarity"):
            hyper["in_channels"] = 2  # (absent: 1, so default models' files stay as they were)
        return hyper


class CnnRecency(_ImageMethod):
    name = "cnn_recency"
    representation = "recency"
    window = "full"
    network = "cnn_recency"
    classifier = RecencyClassifier

    def spec(self, options, roi):
        return inputs.default_spec(roi, "recency", "full", params={"frames": 4, **options.repr_params})

    def hyper(self, options, shape, n_classes, roi):
        return {"in_channels": int(shape[0]), "num_classes": n_classes, "width": int(options.hyper.get("width", 16))}


# --------------------------------------------------------------------------------------------
# MatrixLSTM


def _event_columns(samples, spec) -> list:
    return [inputs.window_events(s, spec["window"]) for s in samples]


def _flip_events(ev, roi: int, rng):
    """The same flips and transposition for events that :func:`augment_square` does for images."""
    from evsort.inspection.events import Events

    x = ev.x.astype(np.int64)
    y = ev.y.astype(np.int64)
    if rng.integers(2):
        x = roi - 1 - x
    if rng.integers(2):
        y = roi - 1 - y
    if rng.integers(2):
        x, y = y, x
    return Events(ev.t, x, y, ev.p, roi, roi)


class MatrixLstmClassifier(TorchClassifier):
    """MatrixLSTM at inference: the shared LSTM in numba (:mod:`._lstm`), its ResNet-18 in the inference runtime."""

    network = "matrixlstm"

    def __init__(self, mf: ModelFile, net=None):
        super().__init__(mf, net)
        self._lstm_weights = None

    def runner_network(self):
        return self.net.resnet

    def runner_input_shape(self):
        return (self.net.channels, self.net.roi, self.net.roi)

    def prepare(self) -> None:
        super().prepare()
        self.lstm_weights()

    def lstm_weights(self):
        """The LSTM's weights for the numba forward (taken once, like the runner)."""
        if self._lstm_weights is None:
            from ._lstm import LstmWeights

            self._lstm_weights = LstmWeights(self.net.lstm)
        return self._lstm_weights

    def batch_input(self, samples) -> np.ndarray:
        from ._lstm import lstm_surfaces

        net = self.net
        return lstm_surfaces(_event_columns(samples, self.input_spec), net.roi, net.max_per_pixel, self.lstm_weights())


class MatrixLstmMethod(Method):
    name = "matrixlstm"
    representation = "events"
    window = "full"
    network = "matrixlstm"

    def spec(self, options, roi):
        win: dict = {"kind": options.window or "full"}
        if win["kind"] != "full":
            win = inputs.default_spec(
                roi, "histogram", win["kind"], length_us=options.window_length_us, seed=options.seed
            )["window"]
        return {"roi_size": int(roi), "window": win, "representation": "events", "params": {}}

    def train(self, ds, split, options):
        torch = require_torch()

        from .nets import build_network

        spec = self.spec(options, ds.roi_size)
        roi = ds.roi_size
        tr = split.train[: options.max_train] if options.max_train else split.train
        ev_tr = _event_columns(_samples(ds, tr), spec)
        ev_va = _event_columns(_samples(ds, split.val), spec)
        y_tr, y_va = ds.labels[tr], ds.labels[split.val]
        hyper = {
            "roi": roi,
            "num_classes": len(ds.class_names),
            "channels": int(options.hyper.get("channels", 3)),
            "max_per_pixel": int(options.hyper.get("max_per_pixel", 32)),
            "stem": options.hyper.get("stem", "imagenet"),
        }
        torch.manual_seed(options.seed)  # the initial weights too: the same seed gives the same model
        net = build_network(self.network, hyper)

        def train_batch(idx, rng):
            b = [ev_tr[i] for i in idx]
            if rng is not None:
                b = [_flip_events(c, roi, rng) for c in b]
            return b, torch.from_numpy(y_tr[idx])

        res = fit_torch(
            net,
            train_batch,
            y_tr,
            lambda idx: ([ev_va[i] for i in idx], torch.from_numpy(y_va[idx])),
            len(y_va),
            options,
        )
        meta = {
            "method": self.name,
            "classes": ds.class_names,
            "input": {**spec, "shape": [hyper["channels"], roi, roi]},
            "hyper": hyper,
        }
        return MatrixLstmClassifier(ModelFile(meta, {}), net=net), {**_fit_meta(res), "train_samples": len(tr)}

    def load(self, mf):
        return MatrixLstmClassifier(mf)


# --------------------------------------------------------------------------------------------
# SPA


class SpaClassifier(Classifier):
    def __init__(self, mf: ModelFile, network=None):
        from .spa import SpaNetwork, gabor_bank

        super().__init__(mf)
        self.hyper = dict(mf.metadata["hyper"])
        self.network = network or SpaNetwork(0, 0, weights=np.asarray(mf.tensors["w"], np.float32))
        self.bank = gabor_bank()
        if self.network.w.shape[0] != len(self.classes):
            raise ValueError(f"SPA weights for {self.network.w.shape[0]} classes, the model has {len(self.classes)}")

    def traces(self, samples) -> np.ndarray:
        return _spa_traces(inputs.make_inputs(samples, self.input_spec), self.hyper, self.bank)

    def scores(self, samples):
        return self.network.predict_proba(self.traces(samples), float(self.hyper["test_threshold"]))

    def to_model_file(self):
        return ModelFile(self.metadata, {"w": self.network.w}, self.model_file.path)


def _spa_traces(spikes: np.ndarray, hyper: dict, bank) -> np.ndarray:
    from .spa import c1_traces

    # τ_m = T: the window of T is cut in `steps` bins, so one bin decays by exp(-1/steps)
    decay = float(np.exp(-1.0 / spikes.shape[1])) if spikes.ndim == 4 else 0.9
    return (
        np.stack(
            [
                c1_traces(s, pool=int(hyper["pool"]), s1_threshold=float(hyper["s1_threshold"]), decay=decay, bank=bank)
                for s in spikes
            ]
        )
        if len(spikes)
        else np.zeros((0, 1, 1), np.float32)
    )


class SnnSpa(Method):
    name = "snn_spa"
    representation = "spikes"

    def spec(self, options, roi):
        return _spec(options, roi, "spikes", self.window, {"bins": 20, "pool": 1})

    def train(self, ds, split, options):
        from .spa import SpaNetwork, gabor_bank

        spec = self.spec(options, ds.roi_size)
        hyper = {
            "pool": int(options.hyper.get("pool", 4)),
            "s1_threshold": float(options.hyper.get("s1_threshold", 1.0)),
            "train_threshold": float(options.hyper.get("train_threshold", 2.0)),
            "test_threshold": float(options.hyper.get("test_threshold", 1.0)),
            "lr": float(options.hyper.get("lr", 0.05)),
        }
        tr = split.train[: options.max_train] if options.max_train else split.train
        bank = gabor_bank()
        t0 = time.perf_counter()
        tr_tr = _spa_traces(inputs.make_inputs(_samples(ds, tr), spec), hyper, bank)
        tr_va = _spa_traces(inputs.make_inputs(_samples(ds, split.val), spec), hyper, bank)
        y_tr, y_va = ds.labels[tr], ds.labels[split.val]
        prep = time.perf_counter() - t0
        net = SpaNetwork(tr_tr.shape[2], len(ds.class_names), seed=options.seed)
        rng = np.random.default_rng(options.seed)
        best, best_w, best_epoch, since, history = -1.0, net.w.copy(), 0, 0, []
        interrupted = False
        epoch = 0
        try:
            for epoch in range(1, options.epochs + 1):
                order = rng.permutation(len(tr))
                losses = []
                nb = -(-len(tr) // options.batch_size)
                for b in range(nb):
                    idx = order[b * options.batch_size : (b + 1) * options.batch_size]
                    losses.append(net.step(tr_tr[idx], y_tr[idx], hyper["lr"], hyper["train_threshold"]))
                    if options.progress is not None:
                        options.progress(epoch, options.epochs, b + 1, nb, losses[-1], None)
                val = (
                    float((net.predict_proba(tr_va, hyper["test_threshold"]).argmax(1) == y_va).mean())
                    if len(y_va)
                    else float("nan")
                )
                history.append(
                    {"epoch": epoch, "loss": float(np.mean(losses)) if losses else float("nan"), "val_accuracy": val}
                )
                if options.progress is not None:
                    options.progress(epoch, options.epochs, nb, nb, history[-1]["loss"], val)
                score = val if len(y_va) else -history[-1]["loss"]
                if score > best:
                    best, best_w, best_epoch, since = score, net.w.copy(), epoch, 0
                else:
                    since += 1
                    if since >= options.patience:
                        break
        except KeyboardInterrupt:
            interrupted = True
        net.w = best_w
        meta = {
            "method": self.name,
            "classes": ds.class_names,
            "input": {**spec, "shape": list(inputs.input_shape(spec))},
            "hyper": hyper,
        }
        fit = {
            "epochs_run": epoch,
            "best_epoch": best_epoch,
            "best_val_accuracy": best,
            "interrupted": interrupted,
            "seconds": time.perf_counter() - t0,
            "history": history,
            "representation_seconds": prep,
            "train_samples": len(tr),
        }
        return SpaClassifier(ModelFile(meta, {"w": net.w}), network=net), fit

    def load(self, mf):
        return SpaClassifier(mf)


METHODS: dict[str, Method] = {
    m.name: m for m in (HatsSvm(), ResNet18Method(), MatrixLstmMethod(), SnnSpa(), SnnSurrogate(), CnnRecency())
}


def get_method(name: str) -> Method:
    m = METHODS.get(name)
    if m is None:
        raise ConfigError(f"unknown classifier method {name!r}; use one of {', '.join(METHODS)}")
    return m


def untrained_classifier(
    name: str, roi: int, classes: Sequence[str], options: TrainOptions | None = None
) -> Classifier:
    """A classifier of method ``name`` with initial (untrained) weights, for timing inference without a training run.

    Its input spec, network and cost per object are those a trained model of the same options has.
    """
    method = get_method(name)
    options = options or TrainOptions(name)
    spec = method.spec(options, roi)
    n = len(classes)
    meta = {"method": name, "classes": list(classes), "input": dict(spec)}
    if name == "hats_svm":
        features = int(np.prod(inputs.input_shape(spec)))
        return SvmClassifier(
            ModelFile(meta, {"coef": np.zeros((n, features), np.float32), "intercept": np.zeros(n, np.float32)})
        )
    if name == "snn_spa":
        from .spa import SpaNetwork

        pool = int(options.hyper.get("pool", 4))
        side = -(-inputs.input_shape(spec)[-1] // pool)
        hyper = {"pool": pool, "s1_threshold": 1.0, "train_threshold": 2.0, "test_threshold": 1.0, "lr": 0.05}
        return SpaClassifier(ModelFile({**meta, "hyper": hyper}, {}), network=SpaNetwork(4 * side * side, n))
    import torch

    from .nets import build_network

    if name == "matrixlstm":
        hyper = {"roi": roi, "num_classes": n, "channels": 3, "max_per_pixel": 32, "stem": "imagenet"}
        cls: type[TorchClassifier] = MatrixLstmClassifier
    else:
        shape = inputs.input_shape(spec)
        m = method
        hyper = m.hyper(options, shape, n, roi)  # type: ignore[attr-defined]
        cls = m.classifier  # type: ignore[attr-defined]
    torch.manual_seed(0)
    return cls(ModelFile({**meta, "hyper": hyper}, {}), net=build_network(method.network, hyper))
