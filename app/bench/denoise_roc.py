"""Labelled noisy streams and the noise-filter ROC harness.

A *clean* stream comes from a small in-process scene: textured discs (beans,
balls) and belt specks moving across the sensor. Every moving edge that crosses a
pixel centre emits a few events, so signal events are correlated in space and
time the way real edges are. Uncorrelated background activity is then injected
at a known rate (Hz per pixel, Poisson in time, uniform over pixels), optionally
with hot pixels firing at high rates. Each event carries a label (signal, noise
or hot pixel), so a filter's decisions give a true-positive rate
(signal kept / signal) and a false-positive rate (noise kept / noise).

:func:`sweep` runs the spatio-temporal filter over a grid of ``dt`` and ``k``
values and returns one :class:`RocPoint` per setting; :func:`write_csv` and
:func:`plot` write the table and the figure that ``evsort bench denoise-roc``
produces. The synthetic scene generator of ``datasets/`` can be plugged in through
:func:`label_stream`, which takes any clean :class:`Events`.
"""

from __future__ import annotations

import csv
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Iterable, NamedTuple, Sequence

import numba
import numpy as np

from evsort.inspection.events import Events

__all__ = [
    "SIGNAL",
    "NOISE",
    "HOT",
    "LabelledEvents",
    "moving_scene",
    "label_stream",
    "clean_scene",
    "conveyor_recording",
    "RocPoint",
    "evaluate",
    "sweep",
    "write_csv",
    "plot",
]

#: Labels of :class:`LabelledEvents`.
SIGNAL, NOISE, HOT = np.int8(0), np.int8(1), np.int8(2)


@dataclass
class LabelledEvents:
    """Events with one label per event (:data:`SIGNAL`, :data:`NOISE` or :data:`HOT`)."""

    events: Events
    labels: np.ndarray

    def __len__(self) -> int:
        return len(self.events)

    def count(self, label: int) -> int:
        return int(np.count_nonzero(self.labels == label))


# --- clean scene ------------------------------------------------------------------------


class Discs(NamedTuple):
    """The discs of :func:`_scene_kernel`, one array entry per disc."""

    t0: np.ndarray  #: time (µs, float) at which the disc's centre is one radius left of the sensor
    y: np.ndarray  #: row of its centre (px)
    r: np.ndarray  #: radius (px)
    v: np.ndarray  #: speed in +x (px/µs)
    pol: np.ndarray  #: polarity of its leading outline (int8, ±1)
    stripes: np.ndarray  #: (n, k) stripe offsets as fractions of the radius; NaN = none


class Emission(NamedTuple):
    """How :func:`_scene_kernel` turns edge crossings into events."""

    width: int
    height: int
    duration_us: float
    step_us: float  #: motion step: edges move linearly within one
    events_per_crossing: int  #: events an edge emits at each pixel centre it crosses
    spread_us: float  #: those events spread uniformly over this long


@numba.njit(cache=True, nogil=True)
def _scene_kernel(scene, discs, seed, cap):
    """Edge-crossing events of discs moving in +x; returns (t, x, y, p, n) unsorted, n = -1 when ``cap`` is short.

    ``scene`` is an :class:`Emission`, ``discs`` :class:`Discs`. A disc ``i`` enters at the left at ``t0[i]`` with
    its centre ``r[i]`` left of the sensor and moves at ``v[i]`` px/µs. Its outline and its internal stripes
    (offsets ``stripes[i, :] * r`` from the centre, NaN = none) are edges; an edge that crosses a pixel centre during
    a step emits ``events_per_crossing`` events there, spread over ``spread_us`` µs. Leading outline: polarity
    ``pol[i]``; trailing outline: the opposite; stripes alternate.
    """
    width, height, duration_us, step_us, events_per_crossing, spread_us = scene
    obj_t0, obj_y, obj_r, obj_v, obj_pol, stripes = discs
    np.random.seed(seed)
    t = np.empty(cap, np.int64)
    x = np.empty(cap, np.uint16)
    y = np.empty(cap, np.uint16)
    p = np.empty(cap, np.int8)
    n = 0
    n_obj = obj_t0.shape[0]
    n_str = stripes.shape[1]
    edges = np.empty(2 + n_str, np.float64)
    epol = np.empty(2 + n_str, np.int8)
    for s in range(int(duration_us // step_us)):
        ta = s * step_us
        tb = ta + step_us
        for i in range(n_obj):
            if tb <= obj_t0[i]:
                continue
            r = obj_r[i]
            ca = -r + (ta - obj_t0[i]) * obj_v[i]
            cb = -r + (tb - obj_t0[i]) * obj_v[i]
            if ca - r > width:
                continue
            if ca < -r:
                ca = -r
            moved = cb - ca
            if moved <= 0:
                continue
            yc = obj_y[i]
            for row in range(max(0, int(math.ceil(yc - r))), min(height, int(math.floor(yc + r)) + 1)):
                dy = row - yc
                w2 = r * r - dy * dy
                if w2 <= 0:
                    continue
                w = math.sqrt(w2)
                ne = 0
                edges[ne] = w
                epol[ne] = obj_pol[i]
                ne += 1
                edges[ne] = -w
                epol[ne] = -obj_pol[i]
                ne += 1
                for k in range(n_str):
                    off = stripes[i, k] * r
                    if off == off and abs(off) < w:
                        edges[ne] = off
                        epol[ne] = obj_pol[i] if k % 2 == 0 else -obj_pol[i]
                        ne += 1
                for e in range(ne):
                    xa = ca + edges[e]
                    xb = cb + edges[e]
                    c0 = int(math.ceil(xa - 0.5))
                    c1 = int(math.ceil(xb - 0.5))
                    for c in range(max(c0, 0), min(c1, width)):
                        tc = ta + step_us * ((c + 0.5 - xa) / moved)
                        for _ in range(events_per_crossing):
                            if n >= cap:
                                return t, x, y, p, -1
                            t[n] = np.int64(tc + np.random.random() * spread_us)
                            x[n] = c
                            y[n] = row
                            p[n] = epol[e]
                            n += 1
    return t, x, y, p, n


def moving_scene(
    width: int = 346,
    height: int = 260,
    duration_us: int = 1_000_000,
    *,
    objects_per_s: float = 20.0,
    radius_px: tuple[float, float] = (25.0, 45.0),
    speed_px_per_ms: float = 3.0,
    specks_per_s: float = 400.0,
    events_per_crossing: int = 2,
    seed: int = 0,
) -> Events:
    """A clean conveyor-like stream: textured discs and small belt specks moving in +x.

    Parameters
    ----------
    width, height : int
        Sensor size.
    duration_us : int
        Length of the stream.
    objects_per_s : float
        Discs (objects) entering per second, at random rows.
    radius_px : (float, float)
        Range of disc radii.
    speed_px_per_ms : float
        Belt speed on the sensor.
    specks_per_s : float
        Small dots (radius 1–2.5 px) of belt texture entering per second.
    events_per_crossing : int
        Events an edge emits at each pixel it crosses.
    seed : int
        Random seed; the same seed gives the same stream.
    """
    rng = np.random.default_rng(seed)
    v = speed_px_per_ms / 1000.0
    n_obj = rng.poisson(objects_per_s * duration_us / 1e6) + 1
    n_spk = rng.poisson(specks_per_s * duration_us / 1e6)
    t0 = np.concatenate(
        [rng.uniform(-width / v * 0.5, duration_us, n_obj), rng.uniform(-width / v, duration_us, n_spk)]
    )
    r = np.concatenate([rng.uniform(*radius_px, n_obj), rng.uniform(1.0, 2.5, n_spk)])
    yc = rng.uniform(0, height, n_obj + n_spk)
    vel = np.full(n_obj + n_spk, v) * rng.uniform(0.97, 1.03, n_obj + n_spk)
    pol = np.where(rng.random(n_obj + n_spk) < 0.5, 1, -1).astype(np.int8)
    stripes = np.full((n_obj + n_spk, 4), np.nan)
    n_str = rng.integers(0, 5, n_obj)
    for i in range(n_obj):
        stripes[i, : n_str[i]] = np.sort(rng.uniform(-0.8, 0.8, n_str[i]))
    step = 100.0
    cap = 4_000_000
    while True:
        tt, xx, yy, pp, n = _scene_kernel(
            Emission(int(width), int(height), float(duration_us), step, int(events_per_crossing), 40.0),
            Discs(t0, yc, r, vel, pol, stripes), int(seed), cap,
        )
        if n >= 0:
            break
        cap *= 2
    keep = (tt[:n] >= 0) & (tt[:n] < duration_us)
    order = np.argsort(tt[:n][keep], kind="stable")
    return Events(tt[:n][keep][order], xx[:n][keep][order], yy[:n][keep][order], pp[:n][keep][order], width, height)


def clean_scene(scene: str = "edges", *, duration_us: int = 500_000, objects: int = 3, seed: int = 0,
                width: int = 346, height: int = 260) -> Events:
    """A noise-free stream: ``"edges"`` (:func:`moving_scene`, in-process and fast) or a
    scene of the synthetic simulator in ``evsort.datasets`` (``"conveyor"``, ``"freefall"``)
    rendered through its DVS pixel model with background activity and hot pixels off."""
    if scene == "edges":
        return moving_scene(width, height, duration_us, seed=seed)
    from evsort.datasets.synthetic import simulate

    rec = simulate(scene, objects=objects, seed=seed, width=width, height=height, noise_hz=0.0, hot_pixels=0,
                   frames=False)
    parts = [c.events for c in rec.chunks()]
    return Events.concatenate(parts, width, height)


# --- noise injection --------------------------------------------------------------------


def label_stream(
    clean: Events,
    noise_hz: float,
    *,
    hot_pixels: int = 0,
    hot_rate_hz: tuple[float, float] = (200.0, 2000.0),
    t_start: int | None = None,
    t_end: int | None = None,
    seed: int = 1,
) -> LabelledEvents:
    """Add uncorrelated noise (and hot pixels) to ``clean`` and label every event.

    Parameters
    ----------
    clean : Events
        The signal; every event of it is labelled :data:`SIGNAL`.
    noise_hz : float
        Background-activity rate per pixel (Poisson, both polarities equally likely).
    hot_pixels : int
        Number of hot pixels, each firing at a rate drawn from ``hot_rate_hz``.
    t_start, t_end : int, optional
        Time span of the noise; default the clean stream's.
    seed : int
        Random seed.
    """
    rng = np.random.default_rng(seed)
    w, h = clean.width, clean.height
    t0 = clean.t_start if t_start is None else t_start
    t1 = (clean.t_end + 1 if len(clean) else 0) if t_end is None else t_end
    t0 = 0 if t0 is None else t0
    span_s = max(t1 - t0, 0) / 1e6
    n_noise = int(rng.poisson(noise_hz * w * h * span_s)) if noise_hz > 0 else 0
    parts_t = [clean.t, rng.integers(t0, max(t1, t0 + 1), n_noise)]
    parts_x = [clean.x, rng.integers(0, w, n_noise).astype(np.uint16)]
    parts_y = [clean.y, rng.integers(0, h, n_noise).astype(np.uint16)]
    parts_p = [clean.p, np.where(rng.random(n_noise) < 0.5, 1, -1).astype(np.int8)]
    parts_l = [np.full(len(clean), SIGNAL), np.full(n_noise, NOISE)]
    if hot_pixels:
        idx = rng.choice(w * h, size=hot_pixels, replace=False)
        for pix, rate in zip(idx, rng.uniform(*hot_rate_hz, hot_pixels)):
            m = int(rng.poisson(rate * span_s))
            parts_t.append(rng.integers(t0, max(t1, t0 + 1), m))
            parts_x.append(np.full(m, pix % w, np.uint16))
            parts_y.append(np.full(m, pix // w, np.uint16))
            parts_p.append(np.where(rng.random(m) < 0.5, 1, -1).astype(np.int8))
            parts_l.append(np.full(m, HOT))
    t = np.concatenate(parts_t).astype(np.int64)
    order = np.argsort(t, kind="stable")
    ev = Events(
        t[order], np.concatenate(parts_x)[order], np.concatenate(parts_y)[order], np.concatenate(parts_p)[order], w, h
    )
    return LabelledEvents(ev, np.concatenate(parts_l).astype(np.int8)[order])


def conveyor_recording(
    n_events: int = 10_000_000,
    width: int = 346,
    height: int = 260,
    *,
    noise_hz: float = 2.0,
    hot_pixels: int = 40,
    seed: int = 0,
) -> LabelledEvents:
    """A simulated conveyor recording of about ``n_events`` events with noise and hot pixels.

    The duration is chosen from the scene's event rate (and stretched when the
    random scene came out sparse) so that signal, noise and hot pixels together
    reach ``n_events``; the stream is then cut to exactly ``n_events``.
    """
    probe_us = 200_000
    probe = moving_scene(width, height, probe_us, seed=seed)
    rate = max(len(probe), 1) / (probe_us / 1e6) + noise_hz * width * height + hot_pixels * 1100.0
    duration = int(math.ceil(n_events / rate * 1e6 * 1.05))
    for _ in range(6):
        clean = moving_scene(width, height, duration, seed=seed)
        out = label_stream(clean, noise_hz, hot_pixels=hot_pixels, t_start=0, t_end=duration, seed=seed + 1)
        if len(out) >= n_events:
            break
        # objects arrive at random: a short stretch can come out sparse, so stretch it
        duration = int(duration * 1.15 * n_events / max(len(out), 1))
    if len(out) > n_events:
        out = LabelledEvents(out.events[:n_events], out.labels[:n_events])
    return out


# --- evaluation -------------------------------------------------------------------------


@dataclass
class RocPoint:
    """One filter setting's result on a labelled stream."""

    noise_hz: float
    dt_us: int
    k: int
    radius: int
    tpr: float
    fpr: float
    signal: int
    noise: int
    kept: int

    def as_dict(self) -> dict:
        return asdict(self)


def evaluate(stream: LabelledEvents, keep: np.ndarray, *, noise_hz: float, dt_us: int, k: int, radius: int) -> RocPoint:
    """TPR (signal kept / signal) and FPR (noise kept / noise) of one decision vector.

    Hot-pixel events count as noise.
    """
    sig = stream.labels == SIGNAL
    n_sig = int(sig.sum())
    n_noise = len(stream) - n_sig
    kept_sig = int(np.count_nonzero(keep & sig))
    kept_noise = int(np.count_nonzero(keep & ~sig))
    return RocPoint(
        noise_hz=float(noise_hz), dt_us=int(dt_us), k=int(k), radius=int(radius),
        tpr=kept_sig / n_sig if n_sig else float("nan"),
        fpr=kept_noise / n_noise if n_noise else float("nan"),
        signal=n_sig, noise=n_noise, kept=int(np.count_nonzero(keep)),
    )


def sweep(
    clean: Events,
    noise_rates_hz: Sequence[float] = (1.0, 5.0),
    dts_us: Sequence[int] = (100, 200, 500, 1000, 2000, 5000, 10000, 20000),
    ks: Sequence[int] = (1, 2, 3),
    *,
    radius: int = 1,
    same_polarity: bool = False,
    seed: int = 1,
) -> list[RocPoint]:
    """Run the spatio-temporal filter over every (noise rate, dt, k) and score it."""
    from evsort.plugins.filters.noise import stc_decisions

    points = []
    for rate in noise_rates_hz:
        stream = label_stream(clean, rate, seed=seed)
        for k in ks:
            for dt in dts_us:
                keep = stc_decisions(stream.events, dt_us=dt, k=k, radius=radius, same_polarity=same_polarity)
                points.append(evaluate(stream, keep, noise_hz=rate, dt_us=dt, k=k, radius=radius))
    return points


def write_csv(points: Iterable[RocPoint], path) -> Path:
    """One row per point: noise_hz, dt_us, k, radius, tpr, fpr, signal, noise, kept."""
    path = Path(path)
    points = list(points)
    with path.open("w", newline="") as f:
        wr = csv.DictWriter(f, fieldnames=list(RocPoint.__dataclass_fields__))
        wr.writeheader()
        for pt in points:
            wr.writerow(pt.as_dict())
    return path


def plot(points: Sequence[RocPoint], path, *, title: str = "spatio-temporal filter ROC") -> Path:
    """One ROC curve (FPR → TPR over dt) per (noise rate, k); dt labels at the points."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    rates = sorted({pt.noise_hz for pt in points})
    fig, axes = plt.subplots(1, len(rates), figsize=(5.2 * len(rates), 4.6), squeeze=False)
    for ax, rate in zip(axes[0], rates):
        ks = sorted({pt.k for pt in points})
        for k in ks:
            curve = sorted((pt for pt in points if pt.noise_hz == rate and pt.k == k), key=lambda q: q.dt_us)
            ax.plot([q.fpr for q in curve], [q.tpr for q in curve], marker="o", label=f"k = {k}")
            # dt grows along every curve; labelling the lowest k's points keeps the plot legible
            if k == ks[0]:
                for q in curve:
                    ax.annotate(f"{q.dt_us}", (q.fpr, q.tpr), fontsize=7, textcoords="offset points", xytext=(4, -10))
        ax.set_xscale("log")
        ax.set_xlabel("false-positive rate (noise kept)")
        ax.set_ylabel("true-positive rate (signal kept)")
        ax.set_title(f"noise {rate:g} Hz/pixel (labels: dt in µs, k = {ks[0]})")
        ax.set_ylim(0, 1.02)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(loc="lower right")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
