"""The training protocol shared by the classifiers: split, early stopping, seeded, interruptible.

Data-set reading and the split live in :mod:`evsort.datasets.classify`; the
methods here see a data set only through its ``labels``, ``class_names``,
``roi_size`` and ``subset(indices)``.

The paper's protocol (ALGORITHMS.md §7): a stratified 80/20 train/test split,
10 % of the training part held out for validation, Adam with learning rate
1e-4, cross-entropy, early stopping once the validation accuracy has not
improved for 5 epochs, at most 50 epochs (here an equal accuracy with a lower
validation loss counts as an improvement: small validation sets saturate). The best epoch's weights are kept;
Ctrl-C stops training and keeps them too.

Before each validation the batch norms' statistics are recomputed from
training batches with the epoch's final weights (:func:`recalibrate_batch_norm`):
the running averages mix statistics of weights from many steps back, which
a network that changes fast (ResNet-18 on 432 beans: training loss 0.06 by
the second epoch) does not have any more. Without it the evaluation-mode
network swung between 100 % and 58 % validation accuracy from one epoch to
the next and predicted one class for most of the test set.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from evsort.inspection.errors import ConfigError

__all__ = [
    "FitResult",
    "Progress",
    "Split",
    "TrainOptions",
    "augment_square",
    "fit_torch",
    "recalibrate_batch_norm",
]

#: ``progress(epoch, epochs, batch, batches, loss, val_accuracy)``; val_accuracy is None until an epoch ends.
Progress = Callable[[int, int, int, int, float, "float | None"], None]


@dataclass
class TrainOptions:
    """What ``evsort train`` sets; the defaults are the paper's protocol."""

    method: str
    representation: str | None = None
    window: str | None = None
    window_length_us: int | None = None
    repr_params: dict = field(default_factory=dict)
    hyper: dict = field(default_factory=dict)
    epochs: int = 50
    patience: int = 5
    lr: float = 1e-4
    batch_size: int = 32
    seed: int = 0
    test_fraction: float = 0.2
    val_fraction: float = 0.1
    augment: bool = True
    max_train: int | None = None
    progress: Progress | None = None
    command: str | None = None

    def __post_init__(self):
        if self.epochs < 1:
            raise ConfigError(f"--epochs must be at least 1, not {self.epochs}")
        if self.patience < 1:
            raise ConfigError(f"patience must be at least 1 epoch, not {self.patience}")
        if not 0.0 <= self.test_fraction < 1.0 or not 0.0 <= self.val_fraction < 1.0:
            raise ConfigError("test and validation fractions must lie in [0, 1)")
        if self.batch_size < 1:
            raise ConfigError(f"batch size must be at least 1, not {self.batch_size}")


@dataclass
class Split:
    """Sample indices of the three parts (into the data set), and how they were drawn."""

    train: np.ndarray
    val: np.ndarray
    test: np.ndarray
    seed: int
    fractions: tuple[float, float, float]
    test_fraction: float = 0.2
    val_fraction: float = 0.1

    def describe(self) -> dict:
        return {
            "seed": self.seed,
            "test_fraction": self.test_fraction,
            "val_fraction": self.val_fraction,
            "fractions": list(self.fractions),
            "counts": [len(self.train), len(self.val), len(self.test)],
        }


def augment_square(x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Random flips and quarter turns of the last two (square) axes, per sample.

    The objects' orientation carries no class (balls spin, beans lie any way).
    """
    out = np.empty_like(x)
    for i in range(x.shape[0]):
        a = x[i]
        k = int(rng.integers(4))
        if k:
            a = np.rot90(a, k, axes=(-2, -1))
        if rng.integers(2):
            a = a[..., ::-1]
        out[i] = a
    return out


#: training samples from which the batch-norm statistics are recomputed after each epoch (8 batches of 32: forward
#: passes only, about a fifth of an epoch's cost for ResNet-18 on the 432 training beans)
CALIBRATION_SAMPLES = 256


def _calibration_batches(train_batch, order: np.ndarray, batch_size: int):
    """The first :data:`CALIBRATION_SAMPLES` of the epoch's order as full batches, without augmentation."""
    n = min(len(order), CALIBRATION_SAMPLES)
    for s in range(0, n, batch_size):
        idx = order[s : min(n, s + batch_size)]
        if idx.shape[0] >= 2:
            yield train_batch(idx, None)[0]


@dataclass
class FitResult:
    state: dict
    epochs_run: int
    best_epoch: int
    best_val_accuracy: float
    history: list[dict]
    interrupted: bool
    seconds: float


def fit_torch(
    net,
    train_batch: Callable[[np.ndarray, np.random.Generator | None], tuple],
    train_targets: np.ndarray,
    val_batch: Callable[[np.ndarray], tuple],
    n_val: int,
    options: TrainOptions,
) -> FitResult:
    """Train ``net`` with Adam and cross-entropy, early stopping on validation accuracy.

    ``train_batch(indices, rng)`` and ``val_batch(indices)`` return ``(input, targets)``
    for the given positions (``rng`` is None when no augmentation is wanted).
    The network ends up holding the best epoch's weights.
    """
    import torch
    from torch.nn import functional as F

    torch.manual_seed(options.seed)
    rng = np.random.default_rng(options.seed)
    opt = torch.optim.Adam(net.parameters(), lr=options.lr)
    n = train_targets.shape[0]
    if n == 0:
        raise ConfigError("no training samples (the data set is too small for the split)")
    batches = -(-n // options.batch_size)
    best: tuple[float, float] = (-float("inf"), 0.0)
    best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
    best_epoch = 0
    history: list[dict] = []
    since_best = 0
    interrupted = False
    t0 = time.perf_counter()
    epoch = 0
    try:
        for epoch in range(1, options.epochs + 1):
            net.train()
            order = rng.permutation(n)
            total = 0.0
            for b in range(batches):
                idx = order[b * options.batch_size : (b + 1) * options.batch_size]
                if idx.shape[0] < 2 and n > 1:
                    continue  # batch norm cannot train on one sample
                x, y = train_batch(idx, rng if options.augment else None)
                opt.zero_grad()
                loss = F.cross_entropy(net(x), y)
                loss.backward()
                opt.step()
                total += float(loss.detach()) * idx.shape[0]
                if options.progress is not None:
                    options.progress(epoch, options.epochs, b + 1, batches, float(loss.detach()), None)
            recalibrate_batch_norm(net, _calibration_batches(train_batch, order, options.batch_size))
            val_acc, val_loss = (
                evaluate_torch(net, val_batch, n_val, options.batch_size, with_loss=True)
                if n_val
                else (float("nan"), float("nan"))
            )
            history.append({"epoch": epoch, "loss": total / n, "val_accuracy": val_acc, "val_loss": val_loss})
            if options.progress is not None:
                options.progress(epoch, options.epochs, batches, batches, total / n, val_acc)
            # the accuracy first, the loss breaks ties: a validation set of 48 beans is 100 % right by the second
            # epoch, and on accuracy alone that epoch's undertrained weights were kept (96.7 % test)
            score = (val_acc, -val_loss) if n_val else (-total / n, 0.0)
            if score > best:
                best, best_epoch, since_best = score, epoch, 0
                best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
            else:
                since_best += 1
                if since_best >= options.patience:
                    break
    except KeyboardInterrupt:
        interrupted = True
    net.load_state_dict(best_state)
    net.eval()
    return FitResult(
        best_state,
        epoch,
        best_epoch,
        float(best[0]) if n_val else float("nan"),
        history,
        interrupted,
        time.perf_counter() - t0,
    )


def recalibrate_batch_norm(net, batches) -> int:
    """Set every batch norm's running mean and variance to the average over ``batches`` (inputs, forward in
    training mode, no gradients); returns how many batches were used (0: the network has no batch norm).

    The average is the plain mean of the per-batch statistics (``momentum=None``); each norm keeps its
    momentum afterwards. The network is left in evaluation mode.
    """
    import torch
    from torch import nn

    norms = [m for m in net.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm) and m.track_running_stats]
    if not norms:
        return 0
    momenta = [m.momentum for m in norms]
    for m in norms:
        m.reset_running_stats()
        m.momentum = None  # cumulative average over the batches below
    used = 0
    net.train()
    try:
        with torch.no_grad():
            for x in batches:
                net(x)
                used += 1
    finally:
        for m, momentum in zip(norms, momenta):
            m.momentum = momentum
        net.eval()
    return used


def evaluate_torch(net, batch: Callable[[np.ndarray], tuple], n: int, batch_size: int, with_loss: bool = False):
    """Accuracy of ``net`` over ``n`` samples served by ``batch(indices)``; with ``with_loss``, ``(accuracy, mean
    cross-entropy)``."""
    import torch
    from torch.nn import functional as F

    net.eval()
    correct = 0
    loss = 0.0
    with torch.no_grad():
        for s in range(0, n, batch_size):
            idx = np.arange(s, min(n, s + batch_size))
            x, y = batch(idx)
            out = net(x)
            correct += int((out.argmax(1) == y).sum())
            loss += float(F.cross_entropy(out, y, reduction="sum"))
    accuracy = correct / max(1, n)
    return (accuracy, loss / max(1, n)) if with_loss else accuracy
