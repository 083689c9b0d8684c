"""Inference runtimes for the torch networks: onnxruntime where it is installed, torch otherwise.

Models are trained and saved in torch (safetensors weights, JSON metadata). For prediction a
classifier asks :func:`make_runner` for a callable ``float32 (n, ...) array -> float32 (n, outputs)``:

``onnxruntime``  the network, batch norms folded, exported in memory to ONNX (torch's TorchScript
                 exporter, a dynamic batch axis) and run by an onnxruntime CPU session with full
                 graph optimisation and as many threads as torch has. Nothing is read from disk:
                 the graph comes from the network just built from the model file's arrays, so
                 loading still never executes code. About half torch's time on one core for
                 ResNet-18 at 60x60 (docs/benchmarks.md).
``torch``        the folded network in channels-last memory layout under ``inference_mode`` (the
                 fastest of the torch variants measured: eager, channels-last, mkldnn, traced and
                 frozen, ``optimize_for_inference``).

``EVSORT_INFERENCE_RUNTIME`` (``auto``, default; ``onnxruntime``; ``torch``) chooses; ``auto`` takes
onnxruntime when ``onnx`` and ``onnxruntime`` import and the export succeeds, torch otherwise.
"""

from __future__ import annotations

import io
import os
import warnings
from collections import OrderedDict
from collections.abc import Callable, Hashable, Sequence

import numpy as np

from evsort.inspection.errors import ConfigError

__all__ = ["RUNTIMES", "RUNTIME_ENV", "OnnxRunner", "TorchRunner", "cached_runner", "make_runner", "requested_runtime"]

#: environment variable that picks the runtime
RUNTIME_ENV = "EVSORT_INFERENCE_RUNTIME"
RUNTIMES = ("auto", "onnxruntime", "torch")

Runner = Callable[[np.ndarray], np.ndarray]


def requested_runtime(runtime: str | None = None) -> str:
    """``runtime``, else ``$EVSORT_INFERENCE_RUNTIME``, else ``auto``; one clear error for an unknown name."""
    choice = (runtime or os.environ.get(RUNTIME_ENV) or "auto").strip().lower()
    if choice not in RUNTIMES:
        raise ConfigError(f"inference runtime {choice!r} (from {RUNTIME_ENV} or --runtime): use {', '.join(RUNTIMES)}")
    return choice


class TorchRunner:
    """The folded network, channels-last, under ``inference_mode``."""

    name = "torch"

    def __init__(self, net):
        import torch

        from .nets import folded_for_inference

        self._torch = torch
        self.net = folded_for_inference(net).to(memory_format=torch.channels_last)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        torch = self._torch
        t = torch.from_numpy(np.ascontiguousarray(x, np.float32))
        if t.ndim == 4:
            t = t.contiguous(memory_format=torch.channels_last)
        with torch.inference_mode():
            return self.net(t).float().numpy()


class OnnxRunner:
    """The folded network exported to ONNX in memory and run by onnxruntime on the CPU.

    Parameters
    ----------
    net : torch.nn.Module
        The network (left as it is: a folded copy is exported).
    example_shape : sequence of int
        Shape of one input without the batch axis (the batch axis is dynamic).
    """

    name = "onnxruntime"

    def __init__(self, net, example_shape: Sequence[int]):
        import onnxruntime as ort
        import torch

        from .nets import folded_for_inference

        graph = io.BytesIO()
        example = torch.zeros(1, *[int(s) for s in example_shape])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation notice, tracer warnings
            torch.onnx.export(
                folded_for_inference(net),
                (example,),
                graph,
                dynamo=False,  # the dynamo exporter needs onnxscript; this one needs only onnx
                input_names=["x"],
                output_names=["y"],
                dynamic_axes={"x": {0: "n"}, "y": {0: "n"}},
            )
        options = ort.SessionOptions()
        options.intra_op_num_threads = max(1, torch.get_num_threads())
        options.inter_op_num_threads = 1
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        options.log_severity_level = 3  # errors only: no per-session chatter on stderr
        self.session = ort.InferenceSession(graph.getvalue(), options, providers=["CPUExecutionProvider"])
        self.outputs = int(self.session.get_outputs()[0].shape[-1])

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.ascontiguousarray(x, np.float32)
        if x.shape[0] == 0:
            return np.zeros((0, self.outputs), np.float32)
        return self.session.run(None, {"x": x})[0]


def _onnx_importable() -> bool:
    try:
        import onnx  # noqa: F401  (the exporter needs it)
        import onnxruntime  # noqa: F401
    except ImportError:
        return False
    return True


def make_runner(net, example_shape: Sequence[int], runtime: str | None = None) -> TorchRunner | OnnxRunner:
    """The runner for ``net`` in the requested runtime (:func:`requested_runtime`); ``auto`` falls back to torch.

    Raises
    ------
    ConfigError
        ``onnxruntime`` was asked for explicitly but is not installed or cannot run this network.
    """
    choice = requested_runtime(runtime)
    if choice != "torch":
        if not _onnx_importable():
            if choice == "onnxruntime":
                raise ConfigError(
                    "inference runtime onnxruntime: the onnx and onnxruntime packages are not installed "
                    "(install evsort's [ml] extra, or set EVSORT_INFERENCE_RUNTIME=torch)"
                )
        else:
            try:
                return OnnxRunner(net, example_shape)
            except Exception as exc:  # an exporter or session failure: torch still runs the network
                if choice == "onnxruntime":
                    raise ConfigError(f"inference runtime onnxruntime cannot run {type(net).__name__}: {exc}") from None
    return TorchRunner(net)


#: runners of models loaded from files, newest last: a batch run builds one pipeline per recording in the same
#: worker process, and each would otherwise export the same network again (0.1-0.9 CPU s each)
_RUNNERS: OrderedDict = OrderedDict()
_RUNNERS_KEPT = 4


def cached_runner(key: Hashable | None, build: Callable[[], TorchRunner | OnnxRunner]) -> TorchRunner | OnnxRunner:
    """``build()``, or the runner built before for the same ``key`` (None: never cached), runtime and threads.

    ``key`` must change whenever the weights may have: the classifiers pass the model file's resolved path,
    modification time and size, taken when they read it.
    """
    if key is None:
        return build()
    import torch

    full = (key, requested_runtime(), torch.get_num_threads())
    runner = _RUNNERS.pop(full, None)
    if runner is None:
        runner = build()
    _RUNNERS[full] = runner
    while len(_RUNNERS) > _RUNNERS_KEPT:
        _RUNNERS.popitem(last=False)
    return runner
