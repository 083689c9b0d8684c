"""MatrixLSTM's shared per-pixel LSTM for inference, in numba: every active pixel's events in one call.

torch runs a packed LSTM one time step at a time over the whole batch of pixels; with 2 inputs
and 3 hidden units each step is a few hundred floating-point operations per pixel, so on one core
its 15 exp / tanh per pixel and step are most of the cost (torch 7-21 ms for a ~45k-event ball sample, a
pixel-at-a-time numba loop about as slow). Here every pixel advances together, each gate a row over the
pixels, with float32 exp / sigmoid / tanh written so LLVM vectorises them (2.6-5.5 ms, loaded;
docs/classifiers.md § Speed). Training keeps torch's LSTM (it needs the gradients); this forward gives the
same last states (tests: 1e-5).
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["LstmWeights", "lstm_last_states", "lstm_surfaces"]


_LOG2E = np.float32(1.4426950408889634)
_LN2_HI = np.float32(0.693359375)  # ln 2 in two parts (Cody and Waite): n * _LN2_HI is exact in float32
_LN2_LO = np.float32(-2.12194440e-4)
_EXP_ARG_MAX = np.float32(87.0)  # exp(-87) is about the smallest normal float32


@numba.njit(cache=True, nogil=True, fastmath=True)
def _exp_neg(a, out, bits, n):
    """``out[:n] = exp(-a[:n])`` for ``a >= 0``, float32, relative error ~1e-7.

    ``math.exp`` is a library call per element that LLVM cannot vectorise; this is ``2^-k * exp(r)`` with
    ``|r| <= ln2 / 2``, ``exp(r)`` a degree-6 Taylor polynomial (error < 2e-8) and ``2^-k`` built in the
    exponent bits of ``bits`` (int32 scratch of the same length), two loops LLVM turns into SIMD code.
    """
    for r in range(n):
        v = min(a[r], _EXP_ARG_MAX)
        k = np.int32(v * _LOG2E + np.float32(0.5))
        x = np.float32(k) * _LN2_HI - v + np.float32(k) * _LN2_LO
        p = np.float32(1.0 / 720.0)
        p = p * x + np.float32(1.0 / 120.0)
        p = p * x + np.float32(1.0 / 24.0)
        p = p * x + np.float32(1.0 / 6.0)
        p = p * x + np.float32(0.5)
        p = p * x + np.float32(1.0)
        out[r] = p * x + np.float32(1.0)
        bits[r] = (np.int32(127) - k) << 23
    scale = bits.view(np.float32)
    for r in range(n):
        out[r] *= scale[r]


@numba.njit(cache=True, nogil=True, fastmath=True)
def _sigmoid(x, out, tmp, bits, n):
    """``out[:n] = 1 / (1 + exp(-x[:n]))`` through :func:`_exp_neg` of ``|x|`` (no overflow either side)."""
    for r in range(n):
        tmp[r] = abs(x[r])
    _exp_neg(tmp, tmp, bits, n)
    for r in range(n):
        s = np.float32(1.0) / (np.float32(1.0) + tmp[r])
        out[r] = s if x[r] >= 0 else tmp[r] * s


@numba.njit(cache=True, nogil=True, fastmath=True)
def _tanh(x, out, tmp, bits, n):
    """``out[:n] = tanh(x[:n])`` as ``sign(x) (1 - e) / (1 + e)``, ``e = exp(-2|x|)``."""
    for r in range(n):
        tmp[r] = np.float32(2.0) * abs(x[r])
    _exp_neg(tmp, tmp, bits, n)
    for r in range(n):
        t = (np.float32(1.0) - tmp[r]) / (np.float32(1.0) + tmp[r])
        out[r] = t if x[r] >= 0 else -t


@numba.njit(cache=True, nogil=True, fastmath=True)
def _last_states_kernel(features, offsets, max_len, w_ih, w_hh, bias, out):
    """``out[k]`` = the last hidden state of the LSTM run over sequence ``k``'s last ``max_len`` events.

    All sequences advance together, one time step at a time (longest first, so the sequences still running
    are a prefix), each quantity a row over the sequences: the loops over sequences are SIMD code. torch's
    gate order (input, forget, cell, output); zero initial state; float32 like torch.
    """
    n_seq = offsets.shape[0] - 1
    n_hidden = w_hh.shape[1]
    n_in = w_ih.shape[1]
    lengths = np.empty(n_seq, np.int64)
    for k in range(n_seq):
        lengths[k] = min(offsets[k + 1] - offsets[k], max_len)
    order = np.argsort(-lengths, kind="mergesort")
    first = np.empty(n_seq, np.int64)  # first kept event of the r-th longest sequence
    running_for = np.empty(n_seq, np.int64)
    for r in range(n_seq):
        first[r] = offsets[order[r] + 1] - lengths[order[r]]
        running_for[r] = lengths[order[r]]
    h = np.zeros((n_hidden, n_seq), np.float32)
    c = np.zeros((n_hidden, n_seq), np.float32)
    gates = np.empty((4 * n_hidden, n_seq), np.float32)
    x = np.empty((n_in, n_seq), np.float32)
    act = np.empty((4, n_seq), np.float32)
    tmp = np.empty(n_seq, np.float32)
    bits = np.empty(n_seq, np.int32)
    active = n_seq
    for t in range(running_for[0] if n_seq else 0):
        while active > 0 and running_for[active - 1] <= t:
            active -= 1
        for i in range(n_in):
            for r in range(active):
                x[i, r] = features[first[r] + t, i]
        for j in range(4 * n_hidden):  # the sequences innermost, so each update is one SIMD loop over a row
            row = gates[j]
            for r in range(active):
                row[r] = bias[j]
            for i in range(n_in):
                w = w_ih[j, i]
                for r in range(active):
                    row[r] += w * x[i, r]
            for i in range(n_hidden):
                w = w_hh[j, i]
                for r in range(active):
                    row[r] += w * h[i, r]
        for j in range(n_hidden):
            _sigmoid(gates[j], act[0], tmp, bits, active)
            _sigmoid(gates[n_hidden + j], act[1], tmp, bits, active)
            _tanh(gates[2 * n_hidden + j], act[2], tmp, bits, active)
            _sigmoid(gates[3 * n_hidden + j], act[3], tmp, bits, active)
            for r in range(active):
                c[j, r] = act[1, r] * c[j, r] + act[0, r] * act[2, r]
            _tanh(c[j], tmp, tmp, bits, active)
            for r in range(active):
                h[j, r] = act[3, r] * tmp[r]
    for r in range(n_seq):
        for j in range(n_hidden):
            out[order[r], j] = h[j, r]


class LstmWeights:
    """A one-layer ``torch.nn.LSTM``'s weights as float32 arrays (the two biases summed).

    Parameters
    ----------
    lstm : torch.nn.LSTM
        One layer, unidirectional, no projection.
    """

    def __init__(self, lstm):
        if lstm.num_layers != 1 or lstm.bidirectional or getattr(lstm, "proj_size", 0):
            raise ValueError("the numba MatrixLSTM forward supports one unidirectional layer without projection")
        self.w_ih = lstm.weight_ih_l0.detach().float().numpy().copy()
        self.w_hh = lstm.weight_hh_l0.detach().float().numpy().copy()
        if lstm.bias:
            self.bias = (lstm.bias_ih_l0 + lstm.bias_hh_l0).detach().float().numpy().copy()
        else:
            self.bias = np.zeros(self.w_ih.shape[0], np.float32)
        self.hidden = int(self.w_hh.shape[1])


def lstm_last_states(features: np.ndarray, offsets: np.ndarray, max_len: int, weights: LstmWeights) -> np.ndarray:
    """``(P, hidden)`` float32 last states, one per sequence ``features[offsets[k]:offsets[k + 1]]``."""
    out = np.zeros((offsets.shape[0] - 1, weights.hidden), np.float32)
    _last_states_kernel(
        np.ascontiguousarray(features, np.float32),
        np.ascontiguousarray(offsets, np.int64),
        int(max_len),
        weights.w_ih,
        weights.w_hh,
        weights.bias,
        out,
    )
    return out


def lstm_surfaces(batch, roi: int, max_per_pixel: int, weights: LstmWeights) -> np.ndarray:
    """MatrixLSTM's ``(n, hidden, roi, roi)`` float32 feature images of a batch of ROI :class:`Events`.

    The same image as :meth:`evsort.plugins.classifiers.nets.MatrixLSTM.surface` (each active pixel's
    last state, zeros elsewhere), from :func:`evsort.plugins.representations.matrixlstm_input`.
    """
    from evsort.plugins.representations import matrixlstm_input

    out = np.zeros((len(batch), weights.hidden, roi, roi), np.float32)
    for k, ev in enumerate(batch):
        if len(ev) == 0:
            continue
        seq = matrixlstm_input(ev)
        if (seq.width, seq.height) != (roi, roi):
            raise ValueError(f"MatrixLSTM: events of a {seq.width}x{seq.height} ROI, the model's is {roi}x{roi}")
        out[k] = seq.scatter(lstm_last_states(seq.features, seq.offsets, max_per_pixel, weights))
    return out
