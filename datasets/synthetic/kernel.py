"""The render-and-detect loop: advance the whole sensor over a run of render steps.

Render step ``k`` happens at ``t_k = k · dt``. At each step only these pixels are
rendered and passed through the pixel model:

- every object's bounding box at ``t_k`` joined with its box at ``t_k - settle``
  (``settle`` covers the low-pass tail after an edge has passed);
- on every ``belt_every``-th step, the belt strip (the belt texture is smooth,
  so it is sampled more coarsely than the objects).

All other pixels see a constant input; their state is brought up to date
lazily the next time they are sampled (:func:`.pixel_model.pixel_sample`
relaxes them over the gap). The last rendered intensity of every pixel stays in
``img``, which the APS frame accumulator averages over the exposure (motion
blur = mean of the sub-frames rendered inside the exposure).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

from evsort.inspection.layout import Layout
from evsort.inspection.numba_cache import drop_stale_cache

from . import pixel_model, render
from .pixel_model import MAX_EVENTS_PER_STEP, pixel_sample
from .render import (
    KIND_BALL,
    P_KIND,
    P_RADIUS,
    P_T_OFF,
    P_T_ON,
    ball_pixel,
    bean_pixel,
    belt_base,
    belt_pixel,
    object_centre,
    object_pose,
)


@numba.njit(cache=True, nogil=True, inline="always")
def _scene_pixel(x, y, ground, obj, active, sprites):
    """Linear intensity of pixel ``(x, y)``: background or belt, then the objects in order.

    ``ground`` is ``(bg_level, belt, belt_y0, base)`` (the belt texture, its first row and its offset now),
    ``active`` ``(act, n_act, cx, cy, cs, sn)`` as :func:`_active_objects` filled it, ``sprites``
    ``(spr_int, spr_alpha)``.
    """
    bg_level, belt, belt_y0, base = ground
    act, n_act, cx, cy, cs, sn = active
    spr_int, spr_alpha = sprites
    by = y - belt_y0
    if belt.shape[0] > 0 and by >= 0 and by < belt.shape[0]:
        val = belt_pixel(belt, by, float(x), base)
    else:
        val = bg_level
    for m in range(n_act):
        j = act[m]
        rr = obj[j, P_RADIUS] + 1.0
        dx = x - cx[m]
        dy = y - cy[m]
        if dx > rr or dx < -rr or dy > rr or dy < -rr:
            continue
        if obj[j, P_KIND] == KIND_BALL:
            v, a = ball_pixel(obj, j, dx, dy, cs[m], sn[m])
        else:
            v, a = bean_pixel(obj, j, dx, dy, cs[m], sn[m], spr_int, spr_alpha)
        if a > 0.0:
            val = a * v + (1.0 - a) * val
    return val


@numba.njit(cache=True, nogil=True)
def _active_objects(obj, t, settle_us, sensor, found):
    """Objects rendered at ``t``: their centres, pose and update rectangles into ``found``. Returns the count.

    ``sensor`` is ``(width, height)``, ``found`` ``(act, cx, cy, cs, sn, rects)``.
    """
    width, height = sensor
    act, cx, cy, cs, sn, rects = found
    n_act = 0
    for j in range(obj.shape[0]):
        if t < obj[j, P_T_ON] or t > obj[j, P_T_OFF]:
            continue
        x1, y1 = object_centre(obj, j, t)
        x0, y0 = object_centre(obj, j, t - settle_us)
        rr = obj[j, P_RADIUS] + 1.0
        rx0 = int(math.floor(min(x0, x1) - rr))
        rx1 = int(math.ceil(max(x0, x1) + rr))
        ry0 = int(math.floor(min(y0, y1) - rr))
        ry1 = int(math.ceil(max(y0, y1) + rr))
        rx0 = max(rx0, 0)
        ry0 = max(ry0, 0)
        rx1 = min(rx1, width - 1)
        ry1 = min(ry1, height - 1)
        ang = object_pose(obj, j, t)
        act[n_act] = j
        cx[n_act] = x1
        cy[n_act] = y1
        cs[n_act] = math.cos(ang)
        sn[n_act] = math.sin(ang)
        rects[n_act, 0] = rx0
        rects[n_act, 1] = ry0
        rects[n_act, 2] = rx1
        rects[n_act, 3] = ry1
        n_act += 1
    return n_act


#: Scalar settings of the render-and-detect loop, one float64 vector (built once per recording by
#: :meth:`~.simulator.SimulatedRecording.chunks`): the render step, the belt's sampling (every
#: ``belt_every``-th step), the sensor size, the pixel model's time constants and dark level, the
#: background level, the belt strip (first sensor row, speed in px/µs), and the APS frames (on when
#: ``frames_on`` is 1: a sub-frame every ``sub_every`` steps during each exposure).
STEP = Layout(
    "simulator step settings",
    (
        "dt_us",
        "belt_every",
        "width",
        "height",
        "tau_us",
        "refractory_us",
        "jitter_us",
        "settle_us",
        "dark",
        "bg_level",
        "belt_y0",
        "belt_speed_px_us",
        "frames_on",
        "frame_period_us",
        "exposure_us",
        "sub_every",
    ),
)
(
    S_DT_US,
    S_BELT_EVERY,
    S_WIDTH,
    S_HEIGHT,
    S_TAU_US,
    S_REFRACTORY_US,
    S_JITTER_US,
    S_SETTLE_US,
    S_DARK,
    S_BG_LEVEL,
    S_BELT_Y0,
    S_BELT_SPEED_PX_US,
    S_FRAMES_ON,
    S_FRAME_PERIOD_US,
    S_EXPOSURE_US,
    S_SUB_EVERY,
) = STEP.offsets()
STEP.verify(globals(), "S_")


class PixelState(NamedTuple):
    """Per-pixel arrays (flat, ``height * width``) the loop updates in place.

    ``u, y, r, ts, tl, n`` and the thresholds ``c_on, c_off`` are the pixel model's
    state (see :func:`.pixel_model.pixel_sample`); ``img`` holds each pixel's last
    rendered linear intensity (float32) and ``stamp`` the last step it was sampled at.
    """

    u: np.ndarray
    y: np.ndarray
    r: np.ndarray
    ts: np.ndarray
    tl: np.ndarray
    n: np.ndarray
    c_on: np.ndarray
    c_off: np.ndarray
    img: np.ndarray
    stamp: np.ndarray


class Scene(NamedTuple):
    """What is rendered: the belt texture (zero rows: no belt; row 0 is sensor row ``belt_y0``), the object
    parameter rows (:data:`.render.N_PARAMS` columns) and the stacked bean sprites (intensity, alpha)."""

    belt: np.ndarray
    obj: np.ndarray
    spr_int: np.ndarray
    spr_alpha: np.ndarray


class FrameBuffer(NamedTuple):
    """APS frame accumulation: the running exposure sum (float64, one per pixel), ``(sub-frames summed, frame
    index)`` (int64[2]), and the finished frames (float32, capacity × pixels) with their exposure starts."""

    acc: np.ndarray
    state: np.ndarray
    frames: np.ndarray
    t: np.ndarray


class EventBuffer(NamedTuple):
    """Output events: time (µs, float64), flat pixel index (int64), polarity (int8)."""

    t: np.ndarray
    i: np.ndarray
    p: np.ndarray


class Scratch(NamedTuple):
    """Per-object work arrays of the kernels (allocated outside: the kernels run without reference counting)."""

    act: np.ndarray
    cx: np.ndarray
    cy: np.ndarray
    cs: np.ndarray
    sn: np.ndarray
    rects: np.ndarray

    @classmethod
    def empty(cls, n_objects: int) -> "Scratch":
        """Scratch for ``n_objects`` objects (at least one row)."""
        n = max(int(n_objects), 1)
        return cls(
            np.empty(n, np.int64), np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty((n, 4), np.int64)
        )


# The kernels are compiled without numba's reference counting (_nrt=False): with
# it, every array touched inside the pixel loop costs atomic increments and
# decrements — measured 7x slower per pixel. They therefore allocate nothing.
_KERNEL = dict(cache=True, nogil=True, error_model="numpy", _nrt=False)


@numba.njit(**_KERNEL)
def render_frame(t, S, scene, img, scratch):
    """Render the whole sensor at time ``t`` into ``img`` (flat, linear intensity).

    ``S`` is the :data:`STEP` vector, ``scene`` a :class:`Scene`, ``scratch`` a :class:`Scratch`.
    """
    width = int(S[S_WIDTH])
    height = int(S[S_HEIGHT])
    bg_level = S[S_BG_LEVEL]
    belt_y0 = int(S[S_BELT_Y0])
    belt, obj, spr_int, spr_alpha = scene
    act, cx, cy, cs, sn, rects = scratch
    n_act = _active_objects(obj, t, S[S_SETTLE_US], (width, height), (act, cx, cy, cs, sn, rects))
    base = belt_base(belt, S[S_BELT_SPEED_PX_US] * t) if belt.shape[0] > 0 else 0.0
    for y in range(height):
        for x in range(width):
            img[y * width + x] = _scene_pixel(
                x, y, (bg_level, belt, belt_y0, base), obj, (act, n_act, cx, cy, cs, sn), (spr_int, spr_alpha)
            )


@numba.njit(**_KERNEL)
def run_steps(steps, S, seed, pixels, scene, frames, out, filled, scratch):
    """Run render steps ``k0 .. k1-1``; stop early when an output buffer could overflow.

    Parameters
    ----------
    steps : (int, int)
        Step range ``(k0, k1)``; step ``k`` renders time ``k * dt_us``.
    S : 1-D float64 array
        The :data:`STEP` settings.
    seed : uint64
        Key of the pixel model's random draws.
    pixels : PixelState
        Pixel state, thresholds, last intensities and sample stamps (updated in place).
    scene : Scene
        Belt texture, object rows and sprites.
    frames : FrameBuffer
        APS accumulation (used when ``S[S_FRAMES_ON]`` is 1): exposure
        ``[f·period, f·period + exposure)``, a sub-frame every ``sub_every`` steps;
        finished frames (mean intensity over the exposure) go to ``frames.frames``
        from row ``n_fr`` on.
    out : EventBuffer
        Event buffers, filled from ``n_out`` on.
    filled : (int, int)
        ``(n_out, n_fr)``: events and frames already in the buffers.
    scratch : Scratch
        At least ``len(scene.obj)`` rows.

    Returns
    -------
    (k, n_out, n_fr) : the first step not run, and the buffer fills.
    """
    k0, k1 = steps
    n_out, n_fr = filled
    dt_us = S[S_DT_US]
    belt_every = int(S[S_BELT_EVERY])
    width = int(S[S_WIDTH])
    height = int(S[S_HEIGHT])
    tau_us = S[S_TAU_US]
    refractory_us = S[S_REFRACTORY_US]
    jitter_us = S[S_JITTER_US]
    settle_us = S[S_SETTLE_US]
    dark = S[S_DARK]
    bg_level = S[S_BG_LEVEL]
    belt_y0 = int(S[S_BELT_Y0])
    belt_speed_px_us = S[S_BELT_SPEED_PX_US]
    frames_on = S[S_FRAMES_ON] != 0.0
    frame_period_us = S[S_FRAME_PERIOD_US]
    exposure_us = S[S_EXPOSURE_US]
    sub_every = int(S[S_SUB_EVERY])
    st_u, st_y, st_r, st_ts, st_tl, st_n, c_on, c_off, img, stamp = pixels
    belt, obj, spr_int, spr_alpha = scene
    acc, acc_state, fr_out, fr_t = frames
    out_t, out_i, out_p = out
    act, cx, cy, cs, sn, rects = scratch
    npx = width * height
    cap = out_t.shape[0]
    h_max = belt_every * dt_us
    e_max = math.exp(-h_max / tau_us) if tau_us > 0.0 else 0.0
    camera = (h_max, e_max, tau_us, refractory_us, jitter_us, seed)
    state = (st_u, st_y, st_r, st_ts, st_tl, st_n)
    thresholds = (c_on, c_off)
    sprites = (spr_int, spr_alpha)
    belt_rows = belt.shape[0]
    k = k0
    while k < k1:
        t = k * dt_us
        n_act = _active_objects(obj, t, settle_us, (width, height), (act, cx, cy, cs, sn, rects))
        belt_step = belt_rows > 0 and (k % belt_every == 0)
        bound = 0
        if belt_step:
            bound += belt_rows * width
        for m in range(n_act):
            # a rectangle wholly outside the sensor is empty (its corners cross over)
            bound += max(rects[m, 2] - rects[m, 0] + 1, 0) * max(rects[m, 3] - rects[m, 1] + 1, 0)
        if n_out + bound * MAX_EVENTS_PER_STEP > cap:
            break  # the caller empties the buffer (it is sized for a full-sensor step)
        if frames_on and n_fr >= fr_out.shape[0]:
            break
        base = belt_base(belt, belt_speed_px_us * t) if belt_rows > 0 else 0.0
        ground = (bg_level, belt, belt_y0, base)
        active = (act, n_act, cx, cy, cs, sn)
        if belt_step:
            for by in range(belt_rows):
                y = belt_y0 + by
                for x in range(width):
                    i = y * width + x
                    val = _scene_pixel(x, y, ground, obj, active, sprites)
                    img[i] = val
                    stamp[i] = k
                    n_out = pixel_sample(i, math.log(val + dark), t, camera, state, thresholds, out, n_out)
        for m in range(n_act):
            for y in range(rects[m, 1], rects[m, 3] + 1):
                for x in range(rects[m, 0], rects[m, 2] + 1):
                    i = y * width + x
                    if stamp[i] == k:
                        continue
                    val = _scene_pixel(x, y, ground, obj, active, sprites)
                    img[i] = val
                    stamp[i] = k
                    n_out = pixel_sample(i, math.log(val + dark), t, camera, state, thresholds, out, n_out)
        if frames_on:
            f = int(t // frame_period_us)
            in_exp = (t - f * frame_period_us) < exposure_us
            if acc_state[0] > 0 and (not in_exp or f != acc_state[1]):
                inv = 1.0 / acc_state[0]
                for i in range(npx):
                    fr_out[n_fr, i] = acc[i] * inv
                    acc[i] = 0.0
                fr_t[n_fr] = int(acc_state[1] * frame_period_us)
                n_fr += 1
                acc_state[0] = 0
            if in_exp and k % sub_every == 0:
                for i in range(npx):
                    acc[i] += img[i]
                acc_state[0] += 1
                acc_state[1] = f
        k += 1
    return k, n_out, n_fr


# the per-pixel functions of pixel_model and render are inlined into these kernels
drop_stale_cache([render_frame, run_steps], [pixel_model.__file__, render.__file__])
