"""The torch networks: ResNet-18, MatrixLSTM, a surrogate-gradient SNN and a compact recency CNN.

Plain torch (torchvision is not used). Every network is built from a JSON-able
``hyper`` dict, stored in the model file, so loading rebuilds the same
architecture and then reads the weights (``load_state_dict`` from safetensors
arrays: no pickle).
"""

from __future__ import annotations

import copy
import math

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

__all__ = [
    "CompactCNN",
    "MatrixLSTM",
    "ResNet18",
    "SurrogateSNN",
    "build_network",
    "folded_for_inference",
    "parameter_count",
]


class BasicBlock(nn.Module):
    """ResNet's two 3x3 convolutions with a shortcut (He et al. 2016)."""

    expansion = 1

    def __init__(self, c_in: int, c_out: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(c_out)
        self.downsample = None
        if stride != 1 or c_in != c_out:
            self.downsample = nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False), nn.BatchNorm2d(c_out))

    def forward(self, x):
        identity = x if self.downsample is None else self.downsample(x)
        out = F.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return F.relu(out + identity)


class ResNet18(nn.Module):
    """ResNet-18: stem, four stages of two basic blocks (64, 128, 256, 512 channels), global average pool, linear.

    Parameters
    ----------
    in_channels : int
        Channels of the input representation (ImageNet: 3).
    num_classes : int
        Outputs (ImageNet: 1000).
    stem : {"imagenet", "small"}
        ``imagenet``: the reference 7x7 stride-2 convolution and 3x3 stride-2 max pool
        (11.69 M parameters for 3 channels, 1000 classes); ``small``: a 3x3
        stride-1 convolution and the max pool, which keeps more resolution for
        60-90 px ROIs at about 4x the compute.
    """

    def __init__(self, in_channels: int = 3, num_classes: int = 1000, stem: str = "imagenet"):
        super().__init__()
        if stem == "imagenet":
            self.conv1 = nn.Conv2d(in_channels, 64, 7, 2, 3, bias=False)
        elif stem == "small":
            self.conv1 = nn.Conv2d(in_channels, 64, 3, 1, 1, bias=False)
        else:
            raise ValueError(f"unknown ResNet stem {stem!r}")
        self.bn1 = nn.BatchNorm2d(64)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        layers = []
        c = 64
        for i, width in enumerate((64, 128, 256, 512)):
            stride = 1 if i == 0 else 2
            layers.append(nn.Sequential(BasicBlock(c, width, stride), BasicBlock(width, width)))
            c = width
        self.layer1, self.layer2, self.layer3, self.layer4 = layers
        self.fc = nn.Linear(512, num_classes)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def forward(self, x):
        x = self.maxpool(F.relu(self.bn1(self.conv1(x))))
        x = self.layer4(self.layer3(self.layer2(self.layer1(x))))
        return self.fc(torch.flatten(F.adaptive_avg_pool2d(x, 1), 1))


# --------------------------------------------------------------------------------------------
# MatrixLSTM


def pixel_sequences(batch, roi: int, max_per_pixel: int):
    """Each sample's events grouped by pixel into padded sequences of MatrixLSTM features, the whole batch together.

    Features per event come from :func:`evsort.plugins.representations.matrixlstm_input`
    (the ResNet18-Ev2Vid setting: polarity and the normalised time since the
    previous event at that pixel). Only the last ``max_per_pixel`` events of a
    pixel are kept: older ones barely move the LSTM's final state and would
    make the padded batch long.

    Parameters
    ----------
    batch : list of Events
        ROI events of each sample.

    Returns
    -------
    feats : ndarray (n_seq, L, 2) float32
    lengths : ndarray (n_seq,) int64
    flat : ndarray (n_seq,) int64
        ``sample * roi * roi + y * roi + x`` of each sequence.
    """
    from evsort.plugins.representations import matrixlstm_input

    all_feats, all_len, all_flat = [], [], []
    for k, ev in enumerate(batch):
        if len(ev) == 0:
            continue
        seq = matrixlstm_input(ev)
        f, lengths = seq.padded(max_per_pixel)
        all_feats.append(f)
        all_len.append(lengths)
        all_flat.append(k * roi * roi + seq.pixels)
    if not all_feats:
        return np.zeros((0, 1, 2), np.float32), np.zeros(0, np.int64), np.zeros(0, np.int64)
    longest = max(f.shape[1] for f in all_feats)
    feats = np.concatenate([np.pad(f, ((0, 0), (0, longest - f.shape[1]), (0, 0))) for f in all_feats])
    return feats, np.concatenate(all_len).astype(np.int64), np.concatenate(all_flat)


class MatrixLSTM(nn.Module):
    """One LSTM shared by every pixel, run over each pixel's event sequence; the last outputs make
    an image for ResNet-18.

    All active pixels of a batch go through one packed LSTM call.
    """

    def __init__(self, roi: int, num_classes: int, channels: int = 3, max_per_pixel: int = 32, stem: str = "imagenet"):
        super().__init__()
        self.roi = int(roi)
        self.channels = int(channels)
        self.max_per_pixel = int(max_per_pixel)
        self.lstm = nn.LSTM(2, self.channels, batch_first=True)
        self.resnet = ResNet18(self.channels, num_classes, stem)

    def surface(self, batch) -> torch.Tensor:
        """The ``(n, channels, roi, roi)`` feature image of a batch (list of ROI :class:`Events`)."""
        feats, lengths, flat = pixel_sequences(batch, self.roi, self.max_per_pixel)
        n = len(batch)
        img = torch.zeros(n * self.roi * self.roi, self.channels)
        if lengths.shape[0]:
            packed = nn.utils.rnn.pack_padded_sequence(
                torch.from_numpy(feats), torch.from_numpy(lengths), batch_first=True, enforce_sorted=False
            )
            _, (h, _) = self.lstm(packed)
            img = img.index_put((torch.from_numpy(flat),), h[-1])
        return img.view(n, self.roi, self.roi, self.channels).permute(0, 3, 1, 2)

    def forward(self, batch):
        return self.resnet(self.surface(batch))


# --------------------------------------------------------------------------------------------
# surrogate-gradient SNN


class _SpikeFn(torch.autograd.Function):
    """Heaviside step forward, fast-sigmoid derivative backward (Zenke & Ganguli's SuperSpike)."""

    scale = 10.0

    @staticmethod
    def forward(ctx, v):
        ctx.save_for_backward(v)
        return (v > 0).to(v.dtype)

    @staticmethod
    def backward(ctx, grad):
        (v,) = ctx.saved_tensors
        return grad / (_SpikeFn.scale * v.abs() + 1.0) ** 2


def _adaptive_pool_matrix(size: int, out: int) -> torch.Tensor:
    """``(out, size)``: row i averages inputs ``floor(i * size / out)`` to ``ceil((i + 1) * size / out) - 1``, the
    windows of ``nn.AdaptiveAvgPool1d``."""
    m = torch.zeros(out, size)
    for i in range(out):
        a, b = (i * size) // out, -(-(i + 1) * size // out)
        m[i, a:b] = 1.0 / (b - a)
    return m


class SurrogateSNN(nn.Module):
    """Two convolutional LIF layers and a leaky integrating readout, trained through surrogate gradients.

    Input: a spike tensor ``(n, T * in_channels, h, w)``, each time step's channels together (``in_channels`` 2:
    OFF and ON spikes, 1: polarity-agnostic, the models before polarity); each time step drives the network once;
    the logits are the readout membrane averaged over time. Each convolution's
    current goes through a batch norm shared by all time steps (threshold-dependent
    batch norm, Zheng et al. AAAI 2021): without it the sparse input spikes
    (~7 % of pixels per step) drive the first layer to threshold at 0.5 % of
    its neurons and the second at none, so the readout starts silent and only
    the surrogate's tails carry gradient. ``norm=False`` builds the network
    without them (models from before the norms were added).
    """

    def __init__(
        self,
        in_side: int,
        num_classes: int,
        channels: int = 16,
        beta: float = 0.9,
        threshold: float = 1.0,
        norm: bool = True,
        in_channels: int = 1,
    ):
        super().__init__()
        self.in_channels = int(in_channels)
        self.beta = float(beta)
        self.threshold = float(threshold)
        # each norm is registered right after its convolution: folded_for_inference() folds the pair
        self.conv1 = nn.Conv2d(self.in_channels, channels, 5, 2, 2)
        self.bn1 = nn.BatchNorm2d(channels) if norm else nn.Identity()
        self.conv2 = nn.Conv2d(channels, 2 * channels, 3, 2, 1)
        self.bn2 = nn.BatchNorm2d(2 * channels) if norm else nn.Identity()
        self.in_side = int(in_side)
        self.side1 = math.ceil(in_side / 2)  # after conv1 (stride 2)
        side = math.ceil(self.side1 / 2)
        self.side2 = side
        # the adaptive average pool to at most 8 x 8 as a matrix on each axis (the same numbers as
        # nn.AdaptiveAvgPool2d, which torch's ONNX exporter cannot size inside this network's time loop)
        self.register_buffer("pool_rows", _adaptive_pool_matrix(side, min(side, 8)), persistent=False)
        self.fc = nn.Linear(2 * channels * min(side, 8) ** 2, num_classes)

    def _lif(self, current: torch.Tensor) -> torch.Tensor:
        """Spikes ``(n, T, ...)`` of LIF neurons driven by ``current`` (n, T, ...): leak, fire, reset by subtraction."""
        v = None
        spikes = []
        for k in range(current.shape[1]):
            v = current[:, k] if v is None else self.beta * v + current[:, k]
            s = _SpikeFn.apply(v - self.threshold)
            v = v - s * self.threshold
            spikes.append(s)
        return torch.stack(spikes, 1)

    def forward(self, x):
        # layer by layer over all time steps (the same as step by step: no layer feeds back), so each convolution
        # and its norm run once on n * T images, and the norm's statistics are over all steps, not one per step
        steps = x.shape[1] // self.in_channels
        c1 = self.bn1(self.conv1(x.reshape(-1, self.in_channels, self.in_side, self.in_side)))
        s1 = self._lif(c1.view(-1, steps, self.conv1.out_channels, self.side1, self.side1))
        c2 = self.bn2(self.conv2(s1.reshape(-1, self.conv1.out_channels, self.side1, self.side1)))
        s2 = self._lif(c2.view(-1, steps, self.conv2.out_channels, self.side2, self.side2))
        pooled = self.pool_rows @ s2 @ self.pool_rows.T  # (n, T, c, 8, 8)
        drive = self.fc(torch.flatten(pooled, 2))
        vo = None
        acc = 0.0
        for k in range(steps):
            vo = drive[:, k] if vo is None else self.beta * vo + drive[:, k]
            acc = acc + vo
        return acc / steps


# --------------------------------------------------------------------------------------------
# compact CNN (seed 000)


class CompactCNN(nn.Module):
    """Three 3x3 convolution blocks (16, 32, 64 channels, max pooling), global average pool, linear."""

    def __init__(self, in_channels: int, num_classes: int, width: int = 16):
        super().__init__()
        layers = []
        c = in_channels
        for w in (width, 2 * width, 4 * width):
            layers += [nn.Conv2d(c, w, 3, 1, 1, bias=False), nn.BatchNorm2d(w), nn.ReLU(inplace=True), nn.MaxPool2d(2)]
            c = w
        self.features = nn.Sequential(*layers)
        self.fc = nn.Linear(c, num_classes)

    def forward(self, x):
        return self.fc(torch.flatten(F.adaptive_avg_pool2d(self.features(x), 1), 1))


def build_network(kind: str, hyper: dict) -> nn.Module:
    """The network of a model file's ``hyper`` (``kind`` is the method's network name)."""
    h = dict(hyper)
    if kind == "resnet18":
        return ResNet18(int(h["in_channels"]), int(h["num_classes"]), str(h.get("stem", "imagenet")))
    if kind == "matrixlstm":
        return MatrixLSTM(
            int(h["roi"]),
            int(h["num_classes"]),
            int(h.get("channels", 3)),
            int(h.get("max_per_pixel", 32)),
            str(h.get("stem", "imagenet")),
        )
    if kind == "snn_surrogate":
        return SurrogateSNN(
            int(h["in_side"]),
            int(h["num_classes"]),
            int(h.get("channels", 16)),
            float(h.get("beta", 0.9)),
            norm=bool(h.get("norm", False)),  # models saved before the norms have no "norm" key
            in_channels=int(h.get("in_channels", 1)),  # nor those before polarity an "in_channels" key
        )
    if kind == "cnn_recency":
        return CompactCNN(int(h["in_channels"]), int(h["num_classes"]), int(h.get("width", 16)))
    raise ValueError(f"unknown network {kind!r}")


def parameter_count(module: nn.Module) -> int:
    return int(sum(p.numel() for p in module.parameters()))


def folded_for_inference(net: nn.Module) -> nn.Module:
    """An evaluation-mode copy of ``net`` with every batch norm folded into the convolution before it.

    In these networks each ``BatchNorm2d`` is registered right after the ``Conv2d`` whose
    output it normalises (ResNet's stem and blocks, their shortcuts, the compact CNN), so a
    ``Conv2d`` child directly followed by a ``BatchNorm2d`` child is one pair: the
    convolution takes the norm's scale and shift (``fuse_conv_bn_eval``) and the norm
    becomes an identity. Same outputs up to float rounding, about 1.6x faster for
    ResNet-18 at 64x64 on one core. ``net`` itself is left as it is (training and saving use it).
    """
    from torch.nn.utils.fusion import fuse_conv_bn_eval

    fast = copy.deepcopy(net).eval()
    for module in list(fast.modules()):
        children = list(module.named_children())
        for (conv_name, conv), (bn_name, bn) in zip(children, children[1:]):
            if isinstance(conv, nn.Conv2d) and isinstance(bn, nn.BatchNorm2d):
                setattr(module, conv_name, fuse_conv_bn_eval(conv, bn))
                setattr(module, bn_name, nn.Identity())
    return fast
