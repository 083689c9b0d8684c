"""The public simulator API: a seeded scene plan rendered lazily into event chunks.

>>> from evsort.datasets.synthetic import simulate
>>> rec = simulate(scene="freefall", objects=3, seed=1)
>>> rec.truth["objects"][0]["label"]            # known before rendering  # doctest: +SKIP
>>> for chunk in rec.chunks(): ...              # events sorted by time, frames beside  # doctest: +SKIP

The recording is produced in fixed 10 ms segments, in time order, so memory
holds one segment's events and the sensor state — never the recording.
Iterating :meth:`SimulatedRecording.chunks` again replays the identical
recording: every random draw is keyed by the seed (and by the segment, frame or
pixel it belongs to), never by the order of consumption.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from evsort.inspection.errors import ConfigError
from evsort.inspection.events import Events, Frames, RecordingChunk

from . import render as R
from .kernel import STEP, EventBuffer, FrameBuffer, PixelState, Scene, Scratch, render_frame, run_steps
from .noise import HotPixelSource, background_activity
from .pixel_model import NEVER, draw_thresholds
from .scenes import (
    TAG_BELT,
    TAG_FRAMES,
    TAG_HOT,
    TAG_NOISE,
    TAG_PIXELS,
    ScenePlan,
    get_scene,
    stream,
)

#: Length of a generated segment, µs (one chunk per segment).
SEGMENT_US = 10_000
#: Event buffer of the render kernel.
_BUFFER_EVENTS = 1 << 21
#: Finished frames the kernel may hold before handing them over.
_FRAME_BUFFER = 2


def truth_path_for(recording_path) -> Path:
    """Where the ground truth of a recording lives: ``rec.aedat4`` → ``rec.truth.json``."""
    p = Path(recording_path)
    return p.with_name(p.name[: -len(p.suffix)] + ".truth.json" if p.suffix else p.name + ".truth.json")


class SimulatedRecording:
    """A recording of a scene plan, generated on demand.

    Attributes
    ----------
    plan : ScenePlan
        Everything decided from the seed.
    width, height : int
        Sensor size.
    duration_us : int
        Length of the recording.
    truth : dict
        Ground truth in the ``.truth.json`` schema, complete before rendering.
    """

    def __init__(self, plan: ScenePlan):
        self.plan = plan
        self.width = plan.width
        self.height = plan.height
        self.duration_us = plan.duration_us
        self.truth = plan.truth

    def __repr__(self) -> str:
        return (
            f"SimulatedRecording(scene={self.plan.scene!r}, objects={len(self.plan.objects)}, seed={self.plan.seed}, "
            f"sensor={self.width}x{self.height}, duration={self.duration_us / 1e6:.3f} s)"
        )

    # ------------------------------------------------------------------------------
    def _belt_texture(self) -> tuple[np.ndarray, int, float]:
        b = self.plan.belt
        if b is None:
            return np.zeros((0, 1), np.float32), 0, 0.0
        tex = R.make_belt_texture(
            stream(self.plan.seed, TAG_BELT),
            b["rows"],
            b["period"],
            level=b["level"],
            contrast=b["contrast"],
            specks_per_kpx=b["specks_per_kpx"],
            speck_contrast=b["speck_contrast"],
        )
        return tex, int(b["y0"]), b["speed_px_s"] * 1e-6

    def _pack(self, objs, sprites: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Parameter rows of ``objs`` and a stack of their sprites (indices patched into the rows)."""
        rows = np.zeros((len(objs), R.N_PARAMS))
        stack = [sprites[o.id] for o in objs if o.sprite_args is not None]
        size = max((s[0].shape[0] for s in stack), default=1)
        spr_i = np.zeros((max(len(stack), 1), size, size), np.float32)
        spr_a = np.zeros_like(spr_i)
        k = 0
        for n, o in enumerate(objs):
            rows[n] = o.row
            if o.sprite_args is not None:
                si, sa = sprites[o.id]
                off = (size - si.shape[0]) // 2
                spr_i[k, off:off + si.shape[0], off:off + si.shape[0]] = si
                spr_a[k, off:off + si.shape[0], off:off + si.shape[0]] = sa
                rows[n, R.P_SPRITE] = k
                rows[n, R.P_SPRITE_SIZE] = size
                k += 1
        return rows, spr_i, spr_a

    def _to_grey(self, mean_intensity: np.ndarray, index: int, prnu: np.ndarray) -> np.ndarray:
        """APS read-out of a frame: gain, per-pixel response non-uniformity, read noise, 8 bits."""
        p = self.plan
        rng = stream(p.seed, TAG_FRAMES, index)
        v = mean_intensity.reshape(p.height, p.width) * p.frame_gain * prnu
        if p.read_noise_dn > 0:
            v = v + rng.normal(0.0, p.read_noise_dn, v.shape)
        return np.clip(np.rint(v), 0, 255).astype(np.uint8)

    def chunks(self) -> Iterator[RecordingChunk]:
        """Generate the recording in time order, one chunk per 10 ms segment.

        Yields
        ------
        RecordingChunk
            ``events`` sorted by time (non-decreasing across chunks), ``frames``
            finished in the segment (or None), and ``extra["sim_time_us"]``, the
            simulated time reached (for progress reports).
        """
        p = self.plan
        W, H = p.width, p.height
        npx = W * H
        px = p.pixel
        rng_px = stream(p.seed, TAG_PIXELS)
        c_on, c_off = draw_thresholds(px, rng_px, H, W)
        c_on, c_off = c_on.ravel(), c_off.ravel()
        belt, belt_y0, belt_speed = self._belt_texture()
        tau = px.tau_us
        settle = p.settle_us
        dt = float(p.step_us)
        seed64 = np.uint64(np.random.SeedSequence(p.seed).generate_state(1, np.uint64)[0])

        # initial state: the scene at t = -pre_roll, each reference at a random point between its
        # thresholds; the belt then runs for the pre-roll so the recording starts in steady state
        k_pre = int(math.ceil(p.pre_roll_us / dt)) if p.belt is not None else 0
        t_init = -k_pre * dt
        img = np.empty(npx, np.float32)
        frames_on = bool(p.frames)
        period = 1e6 / p.fps
        sub_every = max(1, int(round(250.0 / dt)))  # ≤ 4 sub-frames per ms is smooth blur at these speeds
        settings = STEP.pack(
            dt_us=dt, belt_every=p.belt_every, width=W, height=H, tau_us=tau, refractory_us=float(px.refractory_us),
            jitter_us=float(px.jitter_us), settle_us=settle, dark=float(px.dark), bg_level=float(p.background),
            belt_y0=belt_y0, belt_speed_px_us=belt_speed, frames_on=float(frames_on), frame_period_us=period,
            exposure_us=float(p.exposure_us), sub_every=sub_every,
        )
        objs0 = [o for o in p.objects if o.t_on <= t_init <= o.t_off]
        sprites: dict[int, tuple[np.ndarray, np.ndarray]] = {
            o.id: o.sprite() for o in objs0 if o.sprite_args is not None
        }
        rows, spr_i, spr_a = self._pack(objs0, sprites)
        render_frame(t_init, settings, Scene(belt, rows, spr_i, spr_a), img, Scratch.empty(len(rows)))
        st_u = np.log(img.astype(np.float64) + px.dark)
        st_y = st_u.copy()
        st_r = st_u - (rng_px.random(npx) * (c_on + c_off) - c_off)
        st_ts = np.full(npx, t_init)
        st_tl = np.full(npx, NEVER)
        st_n = np.zeros(npx, np.uint64)
        stamp = np.full(npx, np.iinfo(np.int64).min, np.int64)
        prnu = 1.0 + 0.01 * rng_px.standard_normal((H, W))
        pixels = PixelState(st_u, st_y, st_r, st_ts, st_tl, st_n, c_on, c_off, img, stamp)
        acc = np.zeros(npx if frames_on else 1)
        acc_state = np.zeros(2, np.int64)
        fr_out = np.empty((_FRAME_BUFFER, npx if frames_on else 1), np.float32)
        fr_t = np.empty(_FRAME_BUFFER, np.int64)
        frame_buffer = FrameBuffer(acc, acc_state, fr_out, fr_t)

        cap = _BUFFER_EVENTS  # grows below when one step could hold more (large sensors)
        out_t = np.empty(cap, np.float64)
        out_i = np.empty(cap, np.int64)
        out_p = np.empty(cap, np.int8)

        hot = HotPixelSource(p.hot, stream(p.seed, TAG_HOT))
        jitter_clip = 3.0 * px.jitter_us
        hold = int(math.ceil(p.belt_every * dt + jitter_clip)) + 1
        held = (np.empty(0, np.int64), np.empty(0, np.uint16), np.empty(0, np.uint16), np.empty(0, np.int8))
        k_next = -k_pre + 1
        n_seg = max(1, int(math.ceil(p.duration_us / SEGMENT_US)))
        order = sorted(p.objects, key=lambda o: o.t_on)
        first_live = 0
        for seg in range(n_seg):
            s0 = seg * SEGMENT_US
            s1 = min((seg + 1) * SEGMENT_US, p.duration_us)
            last = seg == n_seg - 1
            k_end = int(math.floor(s1 / dt)) + 1  # steps with t_k <= s1
            while first_live < len(order) and order[first_live].t_off < s0:
                first_live += 1
            live = [o for o in order[first_live:] if o.t_on <= s1 and o.t_off >= s0]
            for o in live:
                if o.sprite_args is not None and o.id not in sprites:
                    sprites[o.id] = o.sprite()
            for oid in [i for i in sprites if i not in {o.id for o in live}]:
                del sprites[oid]
            rows, spr_i, spr_a = self._pack(live, sprites)
            scene = Scene(belt, rows, spr_i, spr_a)
            scratch = Scratch.empty(len(rows))
            parts_t, parts_i, parts_p = [], [], []
            frames_t, frames_img = [], []
            while k_next < k_end:
                k_before = k_next
                k_next, n_out, n_fr = run_steps(
                    (k_next, k_end), settings, seed64, pixels, scene, frame_buffer, EventBuffer(out_t, out_i, out_p),
                    (0, 0), scratch)
                if k_next == k_before and n_out == 0 and n_fr == 0:
                    # many overlapping objects: one step could overflow the buffer; grow it
                    cap *= 2
                    out_t, out_i, out_p = np.empty(cap, np.float64), np.empty(cap, np.int64), np.empty(cap, np.int8)
                    continue
                if n_out:
                    parts_t.append(np.floor(out_t[:n_out]).astype(np.int64))
                    parts_i.append(out_i[:n_out].copy())
                    parts_p.append(out_p[:n_out].copy())
                for f in range(n_fr):
                    idx = int(round(fr_t[f] / period))
                    frames_t.append(int(fr_t[f]))
                    frames_img.append(self._to_grey(fr_out[f], idx, prnu))
            ev_i = np.concatenate(parts_i) if parts_i else np.empty(0, np.int64)
            if seg == 0 and k_pre:
                # the pre-roll's events belong to no recording
                keep = [pt >= 0 for pt in parts_t]
                parts_t = [pt[m] for pt, m in zip(parts_t, keep)]
                parts_p = [pp[m] for pp, m in zip(parts_p, keep)]
                ev_i = ev_i[np.concatenate(keep)] if keep else ev_i
            t_parts = [held[0], *parts_t]
            x_parts = [held[1], (ev_i % W).astype(np.uint16)]
            y_parts = [held[2], (ev_i // W).astype(np.uint16)]
            p_parts = [held[3], *parts_p]
            if p.noise_hz > 0:
                bt, bx, by, bp = background_activity(stream(p.seed, TAG_NOISE, seg), s0, s1 if s1 > s0 else s0 + 1,
                                                     W, H, p.noise_hz, p.noise_on_fraction)
                t_parts.append(bt)
                x_parts.append(bx)
                y_parts.append(by)
                p_parts.append(bp)
            if p.hot:
                ht, hx, hy, hp = hot.events(s0, s1)
                t_parts.append(ht)
                x_parts.append(hx)
                y_parts.append(hy)
                p_parts.append(hp)
            t = np.concatenate(t_parts)
            np.clip(t, 0, p.duration_us, out=t)
            order_idx = np.argsort(t, kind="stable")
            t = t[order_idx]
            x = np.concatenate(x_parts)[order_idx]
            y = np.concatenate(y_parts)[order_idx]
            pol = np.concatenate(p_parts)[order_idx]
            cut = len(t) if last else int(np.searchsorted(t, s1 - hold, side="left"))
            held = (t[cut:], x[cut:], y[cut:], pol[cut:])
            frames = None
            if frames_img:
                frames = Frames(np.asarray(frames_t, np.int64), np.stack(frames_img),
                                np.full(len(frames_t), int(round(p.exposure_us)), np.int64))
            yield RecordingChunk(events=Events(t[:cut], x[:cut], y[:cut], pol[:cut], W, H), frames=frames,
                                 extra={"sim_time_us": int(s1)})

    # ------------------------------------------------------------------------------
    def read_all(self) -> RecordingChunk:
        """The whole recording in memory: for short recordings and tests only."""
        parts = list(self.chunks())
        return RecordingChunk(events=Events.concatenate([c.events for c in parts], self.width, self.height),
                              frames=Frames.concatenate(c.frames for c in parts))

    def write_into(self, writer, *, progress: Callable[[int, int], None] | None = None) -> tuple[int, int]:
        """Stream the recording into an open :class:`~evsort.inspection.io.Writer`; return (events, frames) written.

        Frames are left out when the writer's format cannot store them.
        """
        n_ev = n_fr = 0
        keep_frames = "frames" in type(writer).streams
        for chunk in self.chunks():
            if not keep_frames:
                chunk.frames = None
            writer.write(chunk)
            n_ev += len(chunk.events)
            n_fr += 0 if chunk.frames is None else len(chunk.frames)
            if progress is not None:
                progress(chunk.extra["sim_time_us"], self.duration_us)
        return n_ev, n_fr

    def write(self, path, *, format: str | None = None, truth: bool = True,
              progress: Callable[[int, int], None] | None = None, **writer_options) -> dict:
        """Write the recording and its ground truth beside it.

        Parameters
        ----------
        path : path-like
            Output file; the format follows the extension unless ``format`` is given
            (:func:`~evsort.inspection.io.open_writer`).
        truth : bool
            Also write ``<name>.truth.json`` (:func:`truth_path_for`).
        progress : callable, optional
            Called as ``progress(sim_time_us, duration_us)`` after each chunk.
        **writer_options
            Passed to the format's writer (e.g. ``compression="zstd"`` for AEDAT4).

        Returns
        -------
        dict
            ``{"events": n, "frames": n, "path": str, "truth": str | None}``.
        """
        from evsort.inspection.io import WRITERS, open_writer

        path = Path(path)
        meta = {"generator": "evsort.datasets.synthetic", "scene": self.plan.scene, "seed": str(self.plan.seed)}
        if writer_options:
            # options are format-specific: build the format's writer ourselves
            open_writer(path, self.width, self.height, format, metadata=meta).close()  # checks format and folder
            name = path.name.lower()
            cls = WRITERS[format] if format else max(
                (c for c in WRITERS.values() if any(name.endswith(e) for e in c.extensions)),
                key=lambda c: max(len(e) for e in c.extensions if name.endswith(e)))
            try:
                w = cls(path, self.width, self.height, metadata=meta, **writer_options)
            except TypeError as e:
                raise ConfigError(
                    f"writer options {sorted(writer_options)} not accepted by the {cls.format} writer: {e}"
                ) from None
        else:
            w = open_writer(path, self.width, self.height, format, metadata=meta)
        with w:
            n_ev, n_fr = self.write_into(w, progress=progress)
        tp = None
        if truth:
            tp = truth_path_for(path)
            write_truth(self.truth, tp)
        return {"events": n_ev, "frames": n_fr, "path": str(path), "truth": None if tp is None else str(tp)}


def write_truth(truth: dict, path) -> None:
    """Write a ground-truth dict as JSON (compact tracks, indented top level)."""
    path = Path(path)
    try:
        path.write_text(json.dumps(truth, separators=(",", ":")) + "\n")
    except OSError as e:
        raise ConfigError(f"cannot write {path}: {e.strerror}") from None


def load_truth(path) -> dict:
    """Read a ``.truth.json`` file; :class:`~evsort.inspection.errors.FormatError` when it is not one."""
    from evsort.inspection.errors import FormatError

    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise FormatError(path, f"cannot read: {e.strerror}") from None
    try:
        truth = json.loads(text)
    except json.JSONDecodeError as e:
        raise FormatError(path, f"not JSON: {e.msg}", line=e.lineno) from None
    missing = [k for k in ("scene", "sensor", "duration_us", "hot_pixels", "objects") if k not in truth]
    if missing:
        raise FormatError(path, f"not a ground-truth file: missing {', '.join(missing)}")
    return truth


def simulate(scene: str = "freefall", objects: int = 10, seed: int = 0, width: int = 346, height: int = 260, *,
             noise_hz=None, hot_pixels=None, frames: bool = True, **scene_params) -> SimulatedRecording:
    """Plan a synthetic inspection recording; render it by iterating :meth:`SimulatedRecording.chunks`.

    Parameters
    ----------
    scene : {"freefall", "conveyor"}
        Which scene (see :mod:`.scenes`).
    objects : int
        Number of objects that pass the camera.
    seed : int
        Makes the recording reproducible: the same arguments give identical events.
    width, height : int
        Sensor size (DAVIS346 by default).
    noise_hz : float or (lo, hi), optional
        Background-activity rate per pixel (default: drawn in 0.05–0.3 Hz).
    hot_pixels : int, (lo, hi), or list of (x, y, rate_hz), optional
        Number of hot pixels (default: 0–4, rates 100–1500 Hz), or the hot pixels themselves.
    frames : bool
        Render APS frames (25 fps by default).
    **scene_params
        Any parameter of the scene (``SCENES[scene].specs()``): a number, or a
        ``(lo, hi)`` range drawn per recording or per object.

    Returns
    -------
    SimulatedRecording

    Raises
    ------
    ConfigError
        Unknown scene or parameter, or a bad value.
    """
    cls = get_scene(scene)
    given = dict(scene_params)
    explicit_hot = None
    if noise_hz is not None:
        given["noise_hz"] = noise_hz
    if hot_pixels is not None:
        if isinstance(hot_pixels, (list, tuple)) and hot_pixels and isinstance(hot_pixels[0], (list, tuple)):
            explicit_hot = [tuple(h) for h in hot_pixels]
            given["hot_pixels"] = 0
        else:
            given["hot_pixels"] = hot_pixels
    given["frames"] = frames
    plan = cls.plan(objects, seed, width, height, **given)
    if explicit_hot is not None:
        from .noise import HotPixel

        hot = []
        for h in explicit_hot:
            if len(h) not in (3, 4):
                raise ConfigError(f"a hot pixel is (x, y, rate_hz[, on_fraction]), got {h!r}")
            x, y, rate = int(h[0]), int(h[1]), float(h[2])
            if not (0 <= x < plan.width and 0 <= y < plan.height) or rate < 0:
                raise ConfigError(
                    f"hot pixel {h!r} lies outside the {plan.width}x{plan.height} sensor or has a negative rate"
                )
            hot.append(HotPixel(x, y, rate, float(h[3]) if len(h) == 4 else 1.0))
        plan.hot = hot
        plan.truth["hot_pixels"] = [[h.x, h.y, round(h.rate_hz, 3)] for h in hot]
    return SimulatedRecording(plan)
