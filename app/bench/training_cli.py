"""``evsort bench training``: one training step of each torch classifier on one core, and where its time goes.

Per method and representation: the CPU time to make one sample's training input (window + representation, as
``evsort train`` makes it before the first epoch), and of one batch's forward pass, backward pass and Adam step
(the best of ``--repeat`` steps after a warm-up step), with the samples per CPU second that gives. Epoch time
on a data set is about ``training samples / samples_per_cpu_s`` plus the validation pass; the inputs are made once.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import typer

from evsort.inspection.errors import ConfigError

#: (method, representation) pairs timed by default: the Table 2 networks
CONFIGS = (
    ("resnet18", "hats"),
    ("resnet18", "reconstruction"),
    ("resnet18", "frames"),
    ("matrixlstm", None),
    ("snn_surrogate", None),
    ("cnn_recency", None),
)


def _training_input(name: str, spec: dict, samples: list, labels: np.ndarray):
    """The training input of ``samples`` and its targets, made as the method's ``train`` makes them."""
    import torch

    from evsort.plugins.classifiers import inputs, methods

    if name == "cnn_recency":
        k = int(spec["params"]["frames"])
        return torch.from_numpy(methods.vote_frames(samples, spec)), torch.from_numpy(np.repeat(labels, k))
    if name == "matrixlstm":
        return methods._event_columns(samples, spec), torch.from_numpy(labels)
    return torch.from_numpy(inputs.make_inputs(samples, spec)), torch.from_numpy(labels)


def bench_training(samples: list, labels: np.ndarray, n_classes: int, configs=CONFIGS, batch: int = 32,
                   repeat: int = 2) -> list[dict]:
    """One row per configuration: input CPU ms per sample; forward, backward + step CPU s per batch; samples/CPU s."""
    import torch
    from torch.nn import functional as F

    from evsort.plugins.classifiers.methods import get_method
    from evsort.plugins.classifiers.nets import build_network, parameter_count
    from evsort.plugins.classifiers.training import TrainOptions

    torch.set_num_threads(1)
    if len(samples) < 2:
        raise ConfigError("time a training step on at least 2 objects")
    roi = samples[0].roi_size
    samples, labels = samples[:batch], np.asarray(labels[:batch], np.int64)
    rows = []
    for name, rep in configs:
        method = get_method(name)
        options = TrainOptions(name, representation=rep)
        spec = method.spec(options, roi)
        _training_input(name, spec, samples[:1], labels[:1])  # warm-up: numba compilation
        c0 = time.process_time()
        x, y = _training_input(name, spec, samples, labels)
        input_cpu = (time.process_time() - c0) / len(samples)
        if name == "matrixlstm":
            hyper = {"roi": roi, "num_classes": n_classes, "channels": 3, "max_per_pixel": 32, "stem": "imagenet"}
        else:
            hyper = method.hyper(options, tuple(x.shape[1:]), n_classes, roi)
        torch.manual_seed(0)
        net = build_network(method.network, hyper).train()
        opt = torch.optim.Adam(net.parameters(), lr=1e-4)
        fwd = bwd = float("inf")
        for _ in range(repeat + 1):  # the first step allocates and warms caches: the best of the others counts
            c0 = time.process_time()
            loss = F.cross_entropy(net(x), y)
            c1 = time.process_time()
            opt.zero_grad()
            loss.backward()
            opt.step()
            c2 = time.process_time()
            fwd, bwd = min(fwd, c1 - c0), min(bwd, c2 - c1)
        rows.append({
            "method": name,
            "representation": spec["representation"],
            "window": spec["window"]["kind"],
            "roi": roi,
            "batch": len(samples),
            "input_shape": list(x.shape[1:]) if hasattr(x, "shape") else None,
            "parameters": parameter_count(net),
            "input_cpu_ms_per_sample": 1e3 * input_cpu,
            "forward_cpu_s": fwd,
            "backward_and_step_cpu_s": bwd,
            "samples_per_cpu_s": len(samples) / (fwd + bwd),
        })
    return rows


def register(app: typer.Typer) -> None:
    from ..cli.main import bench_app

    @bench_app.command("training")
    def bench_training_cmd(
        dataset: Path = typer.Argument(..., help="Object data set (.h5) whose first objects are timed."),
        batch: int = typer.Option(32, "--batch", min=2, help="Batch size (the protocol's: 32)."),
        repeat: int = typer.Option(2, "--repeat", min=1, help="Timed steps after the warm-up step; the best counts."),
        method: list[str] = typer.Option([], "--method", help="Only this method (repeatable)."),
        as_json: bool = typer.Option(False, "--json", help="Rows as a JSON list."),
    ):
        """CPU time of one training step of each torch classifier on one core: input, forward, backward + step."""
        from evsort.datasets.objects_h5 import ObjectDataset

        ds = ObjectDataset(dataset)
        configs = [c for c in CONFIGS if not method or c[0] in method]
        if not configs:
            known = ", ".join(sorted({c[0] for c in CONFIGS}))
            raise ConfigError(f"unknown method(s) {', '.join(method)}; use {known}")
        # spread over the file so every class is in the batch
        idx = np.linspace(0, len(ds) - 1, min(batch, len(ds))).astype(np.int64)
        rows = bench_training(list(ds.subset(idx)), ds.labels[idx], len(ds.class_names), configs, batch, repeat)
        if as_json:
            print(json.dumps(rows))
            return
        for r in rows:
            print(
                f"{r['method']:14s} {r['representation']:14s} {r['window']:5s} ROI {r['roi']} batch {r['batch']}: "
                f"input {r['input_cpu_ms_per_sample']:7.1f} ms/sample, forward {r['forward_cpu_s']:.2f} s, "
                f"backward + step {r['backward_and_step_cpu_s']:.2f} s -> {r['samples_per_cpu_s']:6.1f} samples/CPU s "
                f"({r['parameters'] / 1e6:.2f} M parameters)"
            )
