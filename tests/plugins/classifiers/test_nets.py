"""The networks: ResNet-18's size, MatrixLSTM's per-pixel sequences, the SPA building blocks."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from evsort.inspection.events import Events
from evsort.plugins.classifiers.nets import (
    MatrixLSTM,
    ResNet18,
    SurrogateSNN,
    parameter_count,
    pixel_sequences,
)
from evsort.plugins.classifiers.spa import SpaNetwork, c1_traces, gabor_bank


def test_resnet18_has_the_reference_parameter_count():
    # torchvision's resnet18(): 11,689,512 parameters for 3x224x224 inputs and 1000 classes
    assert parameter_count(ResNet18(3, 1000)) == 11_689_512
    net = ResNet18(2, 4).eval()
    with torch.no_grad():
        assert net(torch.zeros(3, 2, 60, 60)).shape == (3, 4)
        assert ResNet18(1, 2, stem="small").eval()(torch.zeros(1, 1, 32, 32)).shape == (1, 2)


def test_pixel_sequences_group_by_pixel_in_time_order_and_keep_the_last_events():
    roi = 4
    # pixel (1, 0) gets events at t = 0, 10, 30; pixel (2, 3) one event at t = 20
    ev = Events(
        np.array([0, 10, 20, 30]),
        np.array([1, 1, 2, 1]),
        np.array([0, 0, 3, 0]),
        np.array([1, -1, 1, 1], np.int8),
        roi,
        roi,
    )
    feats, lengths, flat = pixel_sequences([ev], roi, max_per_pixel=2)
    assert flat.tolist() == [1, 14]  # y * roi + x
    assert lengths.tolist() == [2, 1]
    # the last two events of pixel 1 in time order: t = 10 (p -1), then t = 30 (p +1, twice the gap of t = 10)
    assert feats[0, :, 0].tolist() == [-1, 1]
    assert np.isclose(feats[0, 1, 1], 2 * feats[0, 0, 1]) and feats[0, 0, 1] > 0
    assert feats[1, 0, 0] == 1
    # a second sample's sequences are offset by roi * roi
    _, _, flat2 = pixel_sequences([ev, ev[:1]], roi, 8)
    assert flat2.tolist() == [1, 14, 16 + 1]


def test_matrixlstm_writes_each_pixel_state_at_its_place():
    torch.manual_seed(0)
    net = MatrixLSTM(8, 2).eval()
    ev = Events(np.array([0, 5]), np.array([3, 3]), np.array([2, 2]), np.array([1, 1], np.int8), 8, 8)
    with torch.no_grad():
        img = net.surface([ev, ev[:0]])
    assert img.shape == (2, 3, 8, 8)
    nz = torch.nonzero(img.abs().sum(1))
    assert nz.tolist() == [[0, 2, 3]]  # sample 0, row y=2, column x=3; the empty sample stays zero


def test_surrogate_snn_passes_gradients_through_spikes():
    net = SurrogateSNN(16, 3)
    x = (torch.rand(2, 5, 16, 16) > 0.7).float()
    net(x).sum().backward()
    assert net.conv1.weight.grad is not None and net.conv1.weight.grad.abs().sum() > 0


def test_gabor_bank_is_four_zero_mean_unit_kernels():
    g = gabor_bank()
    assert g.shape == (4, 5, 5)
    np.testing.assert_allclose(g.sum(axis=(1, 2)), 0, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(g.reshape(4, -1), axis=1), 1, rtol=1e-5)
    # 0° and 90° kernels are transposes of each other
    np.testing.assert_allclose(g[0], g[2].T, atol=1e-6)


def test_c1_fires_where_an_oriented_bar_is_and_spa_learns_two_patterns():
    bank = gabor_bank()
    bar = np.zeros((3, 12, 12), np.float32)
    bar[:, :, 6] = 1  # a vertical bar at every step
    tr = c1_traces(bar, pool=4, s1_threshold=1.0, decay=0.9, bank=bank)
    assert tr.shape == (3, 4 * 3 * 3)
    assert tr[-1].max() > 0 and tr[0].min() >= 0
    # SPA on two linearly separable trace patterns reaches both classes
    rng = np.random.default_rng(0)
    a = np.zeros((20, 4, 6), np.float32)
    a[:10, :, :3] = 1
    a[10:, :, 3:] = 1
    a += rng.uniform(0, 0.1, a.shape).astype(np.float32)
    y = np.r_[np.zeros(10, int), np.ones(10, int)]
    net = SpaNetwork(6, 2, seed=0)
    losses = [net.step(a, y, lr=0.5, threshold=2.0) for _ in range(100)]
    assert losses[-1] < losses[0]
    assert (net.predict_proba(a, 1.0).argmax(1) == y).all()


@pytest.mark.parametrize("kind", ["resnet18", "cnn_recency", "matrixlstm"])
def test_batch_norms_folded_for_inference_give_the_same_outputs(kind):
    from torch import nn

    from evsort.plugins.classifiers.nets import build_network, folded_for_inference

    torch.manual_seed(0)
    hyper = {"in_channels": 2, "num_classes": 3, "roi": 16}
    net = build_network(kind, hyper)
    for m in net.modules():  # batch norms that do something: trained-like statistics and affine parameters
        if isinstance(m, nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
            nn.init.uniform_(m.weight, 0.5, 1.5)
            nn.init.uniform_(m.bias, -0.2, 0.2)
    net.eval()
    fast = folded_for_inference(net)
    assert not any(isinstance(m, nn.BatchNorm2d) for m in fast.modules())
    assert sum(isinstance(m, nn.BatchNorm2d) for m in net.modules()) > 0  # the original is untouched
    if kind == "matrixlstm":
        rng = np.random.default_rng(0)
        n = 300
        x = [Events(np.sort(rng.integers(0, 10_000, n)), rng.integers(0, 16, n), rng.integers(0, 16, n),
                    rng.choice([-1, 1], n), 16, 16)]
    else:
        x = torch.rand(2, 2, 16, 16)
    with torch.inference_mode():
        torch.testing.assert_close(fast(x), net(x), rtol=1e-4, atol=1e-5)
