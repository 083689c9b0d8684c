"""MatrixLSTM's shared per-pixel LSTM for inference: one numba pass over every active pixel's events.

torch runs a packed LSTM one time step at a time over the whole batch of pixels; with 2 inputs
and 3 hidden units each step is a few hundred floating-point operations per pixel, so on one core
its per-step overhead is most of the cost (7-21 ms for a ~50k-event ball sample against ~0.3 ms
here, docs/benchmarks.md). Training keeps torch's LSTM (it needs the gradients); this forward
gives the same last states (tests: 1e-5).
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["LstmWeights", "lstm_last_states", "lstm_surfaces"]


@numba.njit(cache=True, nogil=True)
def _last_states_kernel(features, offsets, max_len, w_ih, w_hh, bias, out):
    """``out[k]`` = the last hidden state of the LSTM run over pixel ``k``'s last ``max_len`` events.

    torch's gate order (input, forget, cell, output); zero initial state; float64 arithmetic.
    """
    n_hidden = w_hh.shape[1]
    n_in = w_ih.shape[1]
    h = np.zeros(n_hidden)
    c = np.zeros(n_hidden)
    gates = np.empty(4 * n_hidden)
    for k in range(offsets.shape[0] - 1):
        stop = offsets[k + 1]
        start = max(offsets[k], stop - max_len)
        h[:] = 0.0
        c[:] = 0.0
        for e in range(start, stop):
            for j in range(4 * n_hidden):
                acc = bias[j]
                for i in range(n_in):
                    acc += w_ih[j, i] * features[e, i]
                for i in range(n_hidden):
                    acc += w_hh[j, i] * h[i]
                gates[j] = acc
            for j in range(n_hidden):
                in_gate = 1.0 / (1.0 + math.exp(-gates[j]))
                forget_gate = 1.0 / (1.0 + math.exp(-gates[n_hidden + j]))
                cell_gate = math.tanh(gates[2 * n_hidden + j])
                out_gate = 1.0 / (1.0 + math.exp(-gates[3 * n_hidden + j]))
                c[j] = forget_gate * c[j] + in_gate * cell_gate
                h[j] = out_gate * math.tanh(c[j])
        for j in range(n_hidden):
            out[k, j] = h[j]


class LstmWeights:
    """A one-layer ``torch.nn.LSTM``'s weights as float64 arrays (the two biases summed).

    Parameters
    ----------
    lstm : torch.nn.LSTM
        One layer, unidirectional, no projection.
    """

    def __init__(self, lstm):
        if lstm.num_layers != 1 or lstm.bidirectional or getattr(lstm, "proj_size", 0):
            raise ValueError("the numba MatrixLSTM forward supports one unidirectional layer without projection")
        self.w_ih = lstm.weight_ih_l0.detach().double().numpy().copy()
        self.w_hh = lstm.weight_hh_l0.detach().double().numpy().copy()
        if lstm.bias:
            self.bias = (lstm.bias_ih_l0 + lstm.bias_hh_l0).detach().double().numpy().copy()
        else:
            self.bias = np.zeros(self.w_ih.shape[0])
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
