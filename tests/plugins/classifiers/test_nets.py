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


def _snn_step_by_step(net: SurrogateSNN, x: torch.Tensor) -> tuple[torch.Tensor, float, float]:
    """The SNN run one time step at a time through both layers (the order a neuromorphic chip runs it), its logits
    and each layer's firing rate; the norms in evaluation mode act per step as they do over all steps."""
    from evsort.plugins.classifiers.nets import _SpikeFn

    v1 = v2 = None
    vo = torch.zeros(x.shape[0], net.fc.out_features)
    acc = torch.zeros_like(vo)
    fired1 = fired2 = 0.0
    c = net.in_channels  # each step's channels lie together: step k is channels k * c to (k + 1) * c - 1
    steps = x.shape[1] // c
    for k in range(steps):
        c1 = net.bn1(net.conv1(x[:, k * c : (k + 1) * c]))
        v1 = c1 if v1 is None else net.beta * v1 + c1
        s1 = _SpikeFn.apply(v1 - net.threshold)
        v1 = v1 - s1 * net.threshold
        c2 = net.bn2(net.conv2(s1))
        v2 = c2 if v2 is None else net.beta * v2 + c2
        s2 = _SpikeFn.apply(v2 - net.threshold)
        v2 = v2 - s2 * net.threshold
        pooled = torch.nn.functional.adaptive_avg_pool2d(s2, net.pool_rows.shape[0])  # torch's own pool
        vo = net.beta * vo + net.fc(torch.flatten(pooled, 1))
        acc = acc + vo
        fired1 += float(s1.mean()) / steps
        fired2 += float(s2.mean()) / steps
    return acc / steps, fired1, fired2


@pytest.mark.parametrize(("norm", "side", "in_channels"), [(True, 20, 1), (False, 20, 1), (True, 45, 1), (True, 20, 2)])
def test_surrogate_snn_layer_by_layer_equals_step_by_step(norm, side, in_channels):
    # side 45: the second layer is 12 x 12, pooled to 8 x 8 by overlapping windows; in_channels 2: OFF / ON spikes
    torch.manual_seed(0)
    net = SurrogateSNN(side, 4, channels=8, norm=norm, in_channels=in_channels).eval()
    x = (torch.rand(3, 6 * in_channels, side, side) < 0.07).float()
    with torch.no_grad():
        expected, _, _ = _snn_step_by_step(net, x)
        torch.testing.assert_close(net(x), expected, rtol=1e-5, atol=1e-6)


def test_surrogate_snn_norms_make_both_layers_fire_on_sparse_input_spikes():
    # ~7 % of the pixels spike per step, like the balls' spike tensors: without the norms the second layer stays
    # silent at initialisation (the readout then sees nothing), with them both layers fire
    x = (torch.rand(8, 12, 30, 30, generator=torch.Generator().manual_seed(1)) < 0.07).float()
    rates = {}
    for norm in (False, True):
        torch.manual_seed(0)
        net = SurrogateSNN(30, 4, norm=norm).train()
        with torch.no_grad():
            _, r1, r2 = _snn_step_by_step(net, x)
        rates[norm] = (r1, r2)
    assert rates[False][1] == 0.0
    assert rates[True][0] > 0.05 and rates[True][1] > 0.05


def test_surrogate_snn_of_an_old_model_file_has_no_norms():
    from torch import nn

    from evsort.plugins.classifiers.nets import build_network

    old = build_network("snn_surrogate", {"in_side": 16, "num_classes": 2, "channels": 4, "beta": 0.9})
    assert not any(isinstance(m, nn.BatchNorm2d) for m in old.modules())
    new = build_network("snn_surrogate", {"in_side": 16, "num_classes": 2, "channels": 4, "norm": True})
    assert sum(isinstance(m, nn.BatchNorm2d) for m in new.modules()) == 2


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


@pytest.mark.parametrize("kind", ["resnet18", "cnn_recency", "matrixlstm", "snn_surrogate"])
def test_batch_norms_folded_for_inference_give_the_same_outputs(kind):
    from torch import nn

    from evsort.plugins.classifiers.nets import build_network, folded_for_inference

    torch.manual_seed(0)
    hyper = {"in_channels": 2, "num_classes": 3, "roi": 16, "in_side": 16, "norm": True}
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
    elif kind == "snn_surrogate":
        x = (torch.rand(2, 6, 16, 16) < 0.3).float()  # 3 steps of OFF / ON spikes (hyper's in_channels 2)
    else:
        x = torch.rand(2, 2, 16, 16)
    with torch.inference_mode():
        torch.testing.assert_close(fast(x), net(x), rtol=1e-4, atol=1e-5)
