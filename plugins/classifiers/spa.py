"""The paper's multi-level SNN with SPA learning (Liu et al., AAAI 2020), in numpy.

Layers, as the paper set them up (its §3.4.4, §4):

1. Input: the windowed events as a spike tensor ``x × y × t`` (polarity-agnostic),
   ``steps`` time steps over the window of length T.
2. S1: four Gabor filters (orientations 0°, 45°, 90°, 135°, one scale) convolve each
   time step's spikes; LIF neurons (membrane time constant τ_m = T) integrate the
   filter responses and fire when their membrane crosses ``s1_threshold`` (then reset).
3. C1: each S1 map is pooled in ``pool × pool`` cells; a C1 neuron fires when any of
   its cell's S1 neurons fires (one-to-one assignment of cells to neurons).
4. Output: fully connected, one neuron per class. Its membrane is the weighted sum
   of the C1 spikes' post-synaptic potentials ``K(t) = exp(-t / τ_m)``.

SPA learning: the search range is the whole window (t_r = T, one segment). For
each output neuron the time ``t_max`` of its peak membrane is found; its firing
rate is the softplus of the peak above the output threshold (2 in training, 1 in
testing), ``r_c = log(1 + exp(V_c(t_max) - θ))``; the class probability is
``P_c = r_c / Σ_k r_k``. The weights follow the gradient of ``-log P_target``
through ``r_c`` at ``t_max`` only — a Tempotron-like update ``Δw_ci ∝ -(∂L/∂r_c) σ(V_c - θ) PSP_i(t_max)``
that raises the target neuron's peak and lowers the others'.
"""

from __future__ import annotations

import numpy as np

__all__ = ["SpaNetwork", "c1_traces", "gabor_bank"]


def gabor_bank(size: int = 5, wavelength: float = 4.0, sigma: float = 1.5, gamma: float = 0.5) -> np.ndarray:
    """Four zero-mean, unit-norm Gabor kernels ``(4, size, size)`` at 0°, 45°, 90°, 135°."""
    r = np.arange(size) - (size - 1) / 2
    xx, yy = np.meshgrid(r, r)
    out = []
    for theta in np.deg2rad([0.0, 45.0, 90.0, 135.0]):
        xr = xx * np.cos(theta) + yy * np.sin(theta)
        yr = -xx * np.sin(theta) + yy * np.cos(theta)
        g = np.exp(-(xr**2 + (gamma * yr) ** 2) / (2 * sigma**2)) * np.cos(2 * np.pi * xr / wavelength)
        g -= g.mean()
        out.append(g / np.linalg.norm(g))
    return np.stack(out).astype(np.float32)


def _conv_same(frames: np.ndarray, kernels: np.ndarray) -> np.ndarray:
    """``(steps, h, w)`` spikes convolved with ``(k, s, s)`` kernels → ``(steps, k, h, w)`` (zero padding)."""
    _steps, _h, _w = frames.shape
    _k, s, _ = kernels.shape
    pad = s // 2
    padded = np.pad(frames, ((0, 0), (pad, pad), (pad, pad)))
    win = np.lib.stride_tricks.sliding_window_view(padded, (s, s), axis=(1, 2))  # steps, h, w, s, s
    return np.einsum("thwij,kij->tkhw", win, kernels[:, ::-1, ::-1], optimize=True)


def c1_traces(spikes: np.ndarray, *, pool: int, s1_threshold: float, decay: float, bank: np.ndarray) -> np.ndarray:
    """The C1 layer's post-synaptic potential traces ``(steps, n_c1)`` for one spike tensor ``(steps, h, w)``."""
    drive = _conv_same(spikes.astype(np.float32), bank)  # steps, 4, h, w
    steps, k, h, w = drive.shape
    v = np.zeros((k, h, w), np.float32)
    ph, pw = -(-h // pool), -(-w // pool)
    psp = np.zeros((k, ph, pw), np.float32)
    out = np.zeros((steps, k * ph * pw), np.float32)
    for t in range(steps):
        v = decay * v + drive[t]
        fired = v >= s1_threshold
        v[fired] = 0.0
        padded = np.zeros((k, ph * pool, pw * pool), bool)
        padded[:, :h, :w] = fired
        c1 = padded.reshape(k, ph, pool, pw, pool).any(axis=(2, 4))
        psp = decay * psp + c1
        out[t] = psp.reshape(-1)
    return out


class SpaNetwork:
    """Output layer weights and the SPA rule over precomputed C1 traces."""

    def __init__(self, n_inputs: int, n_classes: int, seed: int = 0, weights: np.ndarray | None = None):
        rng = np.random.default_rng(seed)
        self.w = weights if weights is not None else rng.normal(0.0, 0.01, (n_classes, n_inputs)).astype(np.float32)

    def peaks(self, traces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Peak membrane of each output neuron and its time step, for ``(n, steps, n_in)`` traces."""
        v = np.einsum("nti,ci->ntc", traces, self.w, optimize=True)
        t_max = v.argmax(axis=1)  # n, c
        v_max = np.take_along_axis(v, t_max[:, None, :], axis=1)[:, 0, :]
        return v_max, t_max

    @staticmethod
    def probabilities(v_max: np.ndarray, threshold: float) -> np.ndarray:
        r = np.logaddexp(0.0, v_max - threshold) + 1e-9  # softplus firing rate
        return r / r.sum(axis=1, keepdims=True)

    def step(self, traces: np.ndarray, targets: np.ndarray, lr: float, threshold: float) -> float:
        """One SPA update on a batch; returns the batch's mean loss."""
        v_max, t_max = self.peaks(traces)
        r = np.logaddexp(0.0, v_max - threshold) + 1e-9
        total = r.sum(axis=1, keepdims=True)
        n, _c = r.shape
        onehot = np.zeros_like(r)
        onehot[np.arange(n), targets] = 1.0
        dl_dr = 1.0 / total - onehot / r[np.arange(n), targets][:, None]
        dl_dv = dl_dr / (1.0 + np.exp(-(v_max - threshold)))  # softplus' = sigmoid
        psp_at_peak = traces[np.arange(n)[:, None], t_max]  # n, c, n_in
        grad = np.einsum("nc,nci->ci", dl_dv, psp_at_peak) / n
        self.w -= (lr * grad).astype(np.float32)
        return float(-np.log(r[np.arange(n), targets] / total[:, 0]).mean())

    def predict_proba(self, traces: np.ndarray, threshold: float) -> np.ndarray:
        v_max, _ = self.peaks(traces)
        return self.probabilities(v_max, threshold)
