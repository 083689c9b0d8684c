"""From an object sample to what a model eats: a window of its events, then a representation.

An *input spec* (a JSON object stored in every model file) says how:

``roi_size``        the ROI the model was trained on
``window``          ``{"kind": "cbw", "length_us": 2500, ...}``, ``{"kind": "random", "length_us": 2500}``
                    or ``{"kind": "full"}``
``representation``  name of a representation (:data:`REPRESENTATIONS`)
``params``          that representation's parameters

The same spec is applied at training and at inference, so a model always sees
what it was trained on. The random window draws its start from the object id
and the spec's ``seed``: the same sample always gets the same window.

Reuse: when window and representation stages ran earlier in the pipeline, their
results are taken instead of computed again — the window when the window stage's
recorded spec (``features["window_spec"]``) equals the model's (CBW with the same
T, N, ρ and step, or the full span), the representation when the stage's record
(``features["made_by"]``) names the same representation, the same parameters and
the same window (:data:`REUSABLE`). Anything else is computed here, so both
paths give the same array and the same decision.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable, Sequence

import numpy as np

from evsort.inspection.errors import ConfigError
from evsort.inspection.events import Events
from evsort.inspection.objects import ObjectSample

__all__ = [
    "REPRESENTATIONS",
    "WINDOW_KINDS",
    "default_spec",
    "input_shape",
    "make_inputs",
    "represent",
    "representation_from_stage",
    "sample_input",
    "window_events",
    "window_from_stage",
]

WINDOW_KINDS = ("cbw", "random", "full")


# --------------------------------------------------------------------------------------------
# windows (the window plugin's functions)


def _random_generator(sample: ObjectSample, seed: int) -> np.random.Generator:
    # per object, so neighbouring samples do not share one offset; crc32, not hash(): the same in every process
    return np.random.default_rng(
        [int(seed) & 0xFFFFFFFF, int(sample.object_id) & 0xFFFFFFFF, zlib.crc32((sample.source or "").encode())]
    )


def _cbw_params(window: dict) -> dict:
    """A CBW window spec's parameters with their defaults filled in (the form two specs are compared in)."""
    return {
        "window_us": int(window.get("length_us", 2500)),
        "n_intervals": int(window.get("intervals", 1)),
        "rho": int(window.get("rho", 1)),
        "step_us": int(window.get("step_us", 50)),
    }


def _same_window(a: dict, b: dict) -> bool:
    """Whether two window specs choose the same window on every sample (CBW and full only: deterministic)."""
    kind = a.get("kind")
    if kind != b.get("kind") or kind not in ("cbw", "full"):
        return False
    return kind == "full" or _cbw_params(a) == _cbw_params(b)


def window_from_stage(sample: ObjectSample, window: dict) -> tuple[int, int] | None:
    """The window a window stage already chose for ``sample``, when its recorded spec equals ``window``; else None."""
    from evsort.plugins.windows.stages import WINDOW_SPEC_KEY

    rec = sample.features.get(WINDOW_SPEC_KEY)
    if not isinstance(rec, dict) or sample.window_us is None or tuple(rec.get("window_us", ())) != sample.window_us:
        return None  # no record, or window_us was changed after the stage that recorded it
    return tuple(sample.window_us) if _same_window(rec.get("spec", {}), window) else None


def window_span(sample: ObjectSample, window: dict) -> tuple[int, int] | None:
    """The ``(t0, t1)`` the window spec picks in the sample's fully-visible span (None for a sample without events)."""
    from evsort.plugins.windows import cbw, full_window, random_window, sample_span

    kind = window.get("kind", "full")
    if kind not in WINDOW_KINDS:
        raise ConfigError(f"unknown window kind {kind!r}; use one of {', '.join(WINDOW_KINDS)}")
    if len(sample.events) == 0:
        return None
    chosen = window_from_stage(sample, window)  # first: a pipeline's window stage has usually chosen already
    if chosen is not None:
        return chosen
    a, b = sample_span(sample)
    if b <= a:
        return None
    if kind == "full":
        return full_window(sample)
    length = int(window.get("length_us", 2500))
    if kind == "random":
        return random_window(sample, window_us=length, seed=_random_generator(sample, int(window.get("seed", 0))))
    return cbw(sample, **_cbw_params(window)).best


def window_events(sample: ObjectSample, window: dict, span: tuple[int, int] | None = ()) -> Events:
    """The events of ``sample`` the window spec selects (within the fully-visible span, when known).

    ``span``: the window already found by :func:`window_span` (searched here when not given).
    """
    if span == ():
        span = window_span(sample, window)
    if span is None:
        return sample.events[:0]
    return sample.events.time_slice(span[0], span[1])


# --------------------------------------------------------------------------------------------
# representations: (windowed events, roi, params, sample) -> float32 (channels, h, w), values about [0, 1]


def _scaled(a: np.ndarray) -> np.ndarray:
    m = float(np.abs(a).max()) if a.size else 0.0
    return a / m if m > 0 else a


def histogram(ev: Events, roi: int, params: dict, sample: ObjectSample) -> np.ndarray:
    """Event counts per polarity (0 = OFF, 1 = ON), ``(2, roi, roi)``, scaled by the largest count."""
    from evsort.plugins import representations as R

    return _scaled(R.histogram(ev))


def time_surface(ev, roi, params, sample):
    from evsort.plugins import representations as R

    return R.time_surface(ev, tau_us=float(params.get("tau_us", 1000.0)))


def recency(ev: Events, roi: int, params: dict, sample: ObjectSample) -> np.ndarray:
    """Polarity-agnostic recency image (seed 000), ``(1, roi, roi)`` in [0, 1]."""
    from evsort.plugins import representations as R

    if len(ev) == 0:
        return np.zeros((1, roi, roi), np.float32)
    return (R.recency(ev, ts_us=float(params.get("ts_us", 20_000.0))).astype(np.float32) / 255.0)[None]


def voxel_grid(ev, roi, params, sample):
    from evsort.plugins import representations as R

    n_bins = int(params.get("n_bins", 5))
    if len(ev) == 0:
        return np.zeros((n_bins, roi, roi), np.float32)
    return _scaled(R.voxel_grid(ev, n_bins=n_bins))


def reconstruction(ev, roi, params, sample):
    """Complementary-filter reconstruction (mid-grey 0.5), ``(1, roi, roi)``."""
    from evsort.plugins import representations as R

    if len(ev) == 0:
        return np.full((1, roi, roi), 0.5, np.float32)
    return R.reconstruction(
        ev, alpha_per_s=float(params.get("alpha_per_s", 400.0)), sigma=float(params.get("sigma", 32.0))
    )[None]


def hats(ev, roi, params, sample):
    """HATS histograms in their image layout, ``(2, roi, roi)`` for K = 3, ρ = 1 (cells of K x K, each (2ρ+1)² bins)."""
    from evsort.plugins import representations as R

    k = int(params.get("cell_size", 3))
    h = R.hats(ev, cell_size=k, rho=int(params.get("rho", 1)), tau_us=float(params.get("tau_us", 1000.0)))
    return R.hats_image(h, roi, roi, k)


def frames(ev: Events, roi: int, params: dict, sample: ObjectSample) -> np.ndarray:
    """The DAVIS frame crop nearest the window's middle, ``(1, roi, roi)`` in [0, 1] (zeros without frames)."""
    out = np.zeros((1, roi, roi), np.float32)
    fr = sample.frames
    if fr is None or len(fr) == 0:
        return out
    mid = int(ev.t[len(ev) // 2]) if len(ev) else (sample.t_start_us + sample.t_end_us) // 2
    k = int(np.argmin(np.abs(fr.t - mid)))
    img = np.asarray(fr.images[k], np.float32)
    if img.ndim == 3:
        img = img.mean(axis=2)
    scale = 255.0 if fr.images.dtype == np.uint8 else (float(img.max()) or 1.0)
    out[0] = img[:roi, :roi] / scale
    return out


def spikes(ev: Events, roi: int, params: dict, sample: ObjectSample) -> np.ndarray:
    """Binary spike tensor, the window cut into ``bins`` time steps: ``(bins, roi', roi')`` polarity-agnostic, or
    with ``polarity`` true ``(bins * 2, roi', roi')``, each step's OFF then ON spikes (step k: channels 2k, 2k + 1).

    ``pool`` (default 1) merges ``pool x pool`` pixels into one input neuron (a spike where any of them fired).
    Keeping polarity apart keeps a stripe's leading and trailing edges apart (an ON line beside an OFF line),
    which the polarity-agnostic tensor merges into one band.
    """
    from evsort.plugins import representations as R

    bins = int(params.get("bins", 16))
    pool = int(params.get("pool", 1))
    polarity = bool(params.get("polarity", False))
    side = -(-roi // pool)
    per_step = 2 if polarity else 1
    if len(ev) == 0:
        return np.zeros((bins * per_step, side, side), np.float32)
    s = R.spikes(ev, n_bins=bins)  # bins, 2 (OFF, ON), h, w
    s = s.reshape(bins * 2, *s.shape[2:]) if polarity else s.max(axis=1)
    if pool > 1:
        padded = np.zeros((len(s), side * pool, side * pool), s.dtype)
        padded[:, :roi, :roi] = s
        s = padded.reshape(len(s), side, pool, side, pool).max(axis=(2, 4))
    return s.astype(np.float32)


Representation = Callable[[Events, int, dict, ObjectSample], np.ndarray]

#: name → function(events, roi, params, sample) -> float32 array (channels, h, w).
REPRESENTATIONS: dict[str, Representation] = {
    "histogram": histogram,
    "time_surface": time_surface,
    "recency": recency,
    "voxel_grid": voxel_grid,
    "reconstruction": reconstruction,
    "hats": hats,
    "frames": frames,
    "spikes": spikes,
}


def _lookup(name: str) -> Representation:
    fn = REPRESENTATIONS.get(name)
    if fn is None:
        raise ConfigError(f"unknown representation {name!r}; use one of {', '.join(REPRESENTATIONS)}")
    return fn


def represent(ev: Events, sample: ObjectSample, spec: dict) -> np.ndarray:
    """Apply the spec's representation to already-windowed events."""
    fn = _lookup(spec["representation"])
    return np.ascontiguousarray(fn(ev, int(spec["roi_size"]), dict(spec.get("params", {})), sample), dtype=np.float32)


def _hats_stage_params(params: dict) -> dict:
    return {
        "cell_size": int(params.get("cell_size", 3)),
        "rho": int(params.get("rho", 1)),
        "tau_us": float(params.get("tau_us", 1000.0)),
        "memory_us": None,
        "decay": "exp",
        "layout": "image",
    }


#: representation → (stage whose array it can reuse, that stage's parameters for the spec's params, what turns the
#: stage's array into this representation). The others differ from their stage in read-out time or scaling.
REUSABLE: dict[str, tuple[str, Callable[[dict], dict], Callable[[np.ndarray], np.ndarray]]] = {
    "hats": ("hats", _hats_stage_params, lambda a: a),
    "histogram": ("histogram", lambda params: {}, _scaled),
}


def representation_from_stage(sample: ObjectSample, spec: dict, span: tuple[int, int] | None = ()) -> np.ndarray | None:
    """The spec's representation taken from a representation stage's output in ``sample.features``, else None.

    ``span``: the spec's window for the sample, when already found (:func:`window_span`).
    """
    from evsort.plugins.representations.stages import MADE_BY_KEY

    reuse = REUSABLE.get(spec["representation"])
    made_by = sample.features.get(MADE_BY_KEY)
    if reuse is None or not isinstance(made_by, dict):
        return None
    stage, stage_params, finish = reuse
    wanted = stage_params(dict(spec.get("params", {})))
    for key, rec in made_by.items():
        if rec.get("stage") != stage or rec.get("params") != wanted or key not in sample.features:
            continue
        if span == ():
            span = window_span(sample, spec["window"])
        if rec.get("window_us") is None or rec["window_us"] != span:
            continue
        return np.ascontiguousarray(finish(np.asarray(sample.features[key])), dtype=np.float32)
    return None


def sample_input(sample: ObjectSample, spec: dict) -> np.ndarray:
    """Window + representation of one sample: reused from earlier stages when they match the spec, else computed."""
    span = window_span(sample, spec["window"])  # once: reused from a window stage or searched here
    reused = representation_from_stage(sample, spec, span)
    if reused is not None:
        return reused
    return represent(window_events(sample, spec["window"], span), sample, spec)


def make_inputs(samples: Sequence[ObjectSample], spec: dict) -> np.ndarray:
    """Window + representation of every sample, stacked: ``(n, channels, h, w)`` float32."""
    arrs = [sample_input(s, spec) for s in samples]
    if not arrs:
        return np.empty((0, *input_shape(spec)), np.float32)
    return arrs[0][None] if len(arrs) == 1 else np.stack(arrs)  # one object at a time is a sorter's usual call


def input_shape(spec: dict) -> tuple[int, ...]:
    """Shape of one input, found by representing an empty sample."""
    roi = int(spec["roi_size"])
    empty = ObjectSample(0, roi, Events.empty(roi, roi), 0, 0, np.empty((0, 5)))
    return tuple(represent(empty.events, empty, spec).shape)


def default_spec(
    roi_size: int,
    representation: str,
    window: str = "cbw",
    *,
    length_us: int | None = None,
    params: dict | None = None,
    seed: int = 0,
) -> dict:
    """An input spec with the paper's defaults: CBW T = 2500 µs (ROI ≤ 60, balls) or 1500 µs (beans), ρ = 1."""
    if window not in WINDOW_KINDS:
        raise ConfigError(f"unknown window kind {window!r}; use one of {', '.join(WINDOW_KINDS)}")
    length = int(length_us or (2500 if roi_size <= 60 else 1500))
    win: dict = {"kind": window}
    if window != "full":
        win["length_us"] = length
    if window == "cbw":
        win.update(rho=1, intervals=1)
    if window == "random":
        win["seed"] = int(seed)
    _lookup(representation)
    return {"roi_size": int(roi_size), "window": win, "representation": representation, "params": dict(params or {})}
