"""The training loop's batch-norm recalibration, with known answers."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from evsort.plugins.classifiers.training import TrainOptions, fit_torch, recalibrate_batch_norm


def _net() -> nn.Sequential:
    torch.manual_seed(0)
    return nn.Sequential(nn.Conv2d(1, 3, 3, padding=1), nn.BatchNorm2d(3), nn.ReLU(), nn.Flatten(), nn.Linear(48, 2))


def test_recalibrated_statistics_are_the_mean_of_the_batch_statistics():
    net = _net()
    bn = net[1]
    bn.running_mean.fill_(50.0)  # stale statistics, far from the data's
    bn.running_var.fill_(1e-3)
    batches = [torch.randn(8, 1, 4, 4) * (k + 1) + k for k in range(3)]
    with torch.no_grad():
        outs = [net[0](b) for b in batches]
    expected_mean = torch.stack([o.mean(dim=(0, 2, 3)) for o in outs]).mean(0)
    expected_var = torch.stack([o.var(dim=(0, 2, 3), unbiased=True) for o in outs]).mean(0)
    assert recalibrate_batch_norm(net, batches) == 3
    torch.testing.assert_close(bn.running_mean, expected_mean)
    torch.testing.assert_close(bn.running_var, expected_var)
    assert bn.momentum == 0.1 and not net.training  # the norm's momentum back, evaluation mode
    assert recalibrate_batch_norm(nn.Linear(2, 2), batches) == 0  # nothing to recalibrate


def _two_classes(shift: float = 1.0):
    rng = np.random.default_rng(0)
    y = np.repeat([0, 1], 32)
    x = (rng.normal(0, 1, (64, 1, 4, 4)) + np.where(y == 1, shift, -shift)[:, None, None, None]).astype(np.float32)
    return x, y


def test_a_saturated_validation_accuracy_keeps_the_epoch_of_lowest_validation_loss():
    x, y = _two_classes(3.0)  # so easy that validation is 100 % right from the first epochs

    def batch(idx, rng=None):
        return torch.from_numpy(x[idx]), torch.from_numpy(y[idx])

    net = _net()
    res = fit_torch(net, batch, y, batch, 64, TrainOptions("t", epochs=6, lr=1e-2, batch_size=16, augment=False))
    acc = [h["val_accuracy"] for h in res.history]
    loss = [h["val_loss"] for h in res.history]
    first_perfect = acc.index(1.0) + 1
    best = max(range(len(acc)), key=lambda i: (acc[i], -loss[i])) + 1
    assert res.best_epoch == best and res.best_val_accuracy == 1.0
    assert res.best_epoch > first_perfect  # on accuracy alone the first 100 % epoch would have been kept


def test_fit_validates_with_statistics_of_the_final_weights():
    # two classes told apart by the sign of the input's mean; the running averages after training mix statistics
    # of early weights, the recalibrated ones are those of the final weights on the training data
    x, y = _two_classes()
    net = _net()

    def train_batch(idx, rng):
        return torch.from_numpy(x[idx]), torch.from_numpy(y[idx])

    options = TrainOptions("t", epochs=10, lr=1e-2, batch_size=64, augment=False)
    res = fit_torch(net, train_batch, y, lambda idx: train_batch(idx, None), 64, options)
    bn = net[1]
    kept_mean, kept_var = bn.running_mean.clone(), bn.running_var.clone()
    # the best epoch's statistics are those of its weights over the calibration batch (all 64 samples here)
    recalibrate_batch_norm(net, [train_batch(np.arange(64), None)[0]])
    torch.testing.assert_close(bn.running_mean, kept_mean)
    torch.testing.assert_close(bn.running_var, kept_var)
    assert res.best_val_accuracy == pytest.approx(1.0)
