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

import numba
import numpy as np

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
def _scene_pixel(x, y, bg_level, belt, belt_y0, base, obj, act, n_act, cx, cy, cs, sn, spr_int, spr_alpha):
    """Linear intensity of pixel ``(x, y)``: background or belt, then the objects in order."""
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
def _active_objects(obj, t, settle_us, width, height, act, cx, cy, cs, sn, rects):
    """Objects rendered at ``t``: their centres, pose and update rectangles. Returns the count."""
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


class Scratch:
    """Per-object work arrays of the kernels (allocated outside: the kernels run without reference counting)."""

    def __init__(self, n_objects: int):
        n = max(int(n_objects), 1)
        self.act = np.empty(n, np.int64)
        self.cx = np.empty(n)
        self.cy = np.empty(n)
        self.cs = np.empty(n)
        self.sn = np.empty(n)
        self.rects = np.empty((n, 4), np.int64)

    def arrays(self):
        return self.act, self.cx, self.cy, self.cs, self.sn, self.rects


# The kernels are compiled without numba's reference counting (_nrt=False): with
# it, every array touched inside the pixel loop costs atomic increments and
# decrements — measured 7x slower per pixel. They therefore allocate nothing.
_KERNEL = dict(cache=True, nogil=True, error_model="numpy", _nrt=False)


@numba.njit(**_KERNEL)
def render_frame(t, width, height, bg_level, belt, belt_y0, belt_speed_px_us, obj, spr_int, spr_alpha, settle_us, img,
                 act, cx, cy, cs, sn, rects):
    """Render the whole sensor at time ``t`` into ``img`` (flat, linear intensity)."""
    n_act = _active_objects(obj, t, settle_us, width, height, act, cx, cy, cs, sn, rects)
    base = belt_base(belt, belt_speed_px_us * t) if belt.shape[0] > 0 else 0.0
    for y in range(height):
        for x in range(width):
            img[y * width + x] = _scene_pixel(
                x, y, bg_level, belt, belt_y0, base, obj, act, n_act, cx, cy, cs, sn, spr_int, spr_alpha
            )


@numba.njit(**_KERNEL)
def run_steps(k0, k1, dt_us, belt_every, width, height,
              st_u, st_y, st_r, st_ts, st_tl, st_n, c_on, c_off, img, stamp,
              tau_us, refractory_us, jitter_us, settle_us, dark, seed,
              bg_level, belt, belt_y0, belt_speed_px_us,
              obj, spr_int, spr_alpha,
              frames_on, frame_period_us, exposure_us, sub_every, acc, acc_state,
              out_t, out_i, out_p, n_out, fr_out, fr_t, n_fr,
              act, cx, cy, cs, sn, rects):
    """Run render steps ``k0 .. k1-1``; stop early when an output buffer could overflow.

    Parameters
    ----------
    k0, k1 : int
        Step range; step ``k`` renders time ``k * dt_us``.
    st_u, st_y, st_r, st_ts, st_tl, st_n, c_on, c_off : 1-D arrays (height*width)
        Pixel state and thresholds (see :func:`.pixel_model.pixel_sample`).
    img : 1-D float32 array (height*width)
        Last rendered linear intensity of each pixel.
    stamp : 1-D int64 array (height*width)
        Last step at which each pixel was sampled.
    belt : 2-D float32 array
        Belt texture (zero rows: no belt); its row 0 is sensor row ``belt_y0``.
    obj, spr_int, spr_alpha : arrays
        Object parameter rows and bean sprites.
    frames_on : bool
        Accumulate APS frames: exposure ``[f·period, f·period + exposure)``,
        a sub-frame every ``sub_every`` steps.
    acc : 1-D float64 array (height*width), acc_state : int64[2]
        Running exposure sum, and (sub-frames summed, frame index).
    out_t, out_i, out_p : arrays
        Event buffers: time (µs, float), flat pixel index, polarity.
    fr_out : 2-D float32 array (capacity, height*width), fr_t : int64 array
        Finished frames (mean intensity over the exposure) and their exposure start.

    act, cx, cy, cs, sn, rects : arrays
        Scratch of at least ``len(obj)`` rows (:class:`Scratch`).

    Returns
    -------
    (k, n_out, n_fr) : the first step not run, and the buffer fills.
    """
    npx = width * height
    cap = out_t.shape[0]
    h_max = belt_every * dt_us
    e_max = math.exp(-h_max / tau_us) if tau_us > 0.0 else 0.0
    belt_rows = belt.shape[0]
    k = k0
    while k < k1:
        t = k * dt_us
        n_act = _active_objects(obj, t, settle_us, width, height, act, cx, cy, cs, sn, rects)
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
        if belt_step:
            for by in range(belt_rows):
                y = belt_y0 + by
                for x in range(width):
                    i = y * width + x
                    val = _scene_pixel(
                        x, y, bg_level, belt, belt_y0, base, obj, act, n_act, cx, cy, cs, sn, spr_int, spr_alpha
                    )
                    img[i] = val
                    stamp[i] = k
                    n_out = pixel_sample(
                        i,
                        math.log(val + dark),
                        t,
                        h_max,
                        e_max,
                        st_u,
                        st_y,
                        st_r,
                        st_ts,
                        st_tl,
                        st_n,
                        c_on,
                        c_off,
                        tau_us,
                        refractory_us,
                        jitter_us,
                        seed,
                        out_t,
                        out_i,
                        out_p,
                        n_out,
                    )
        for m in range(n_act):
            for y in range(rects[m, 1], rects[m, 3] + 1):
                for x in range(rects[m, 0], rects[m, 2] + 1):
                    i = y * width + x
                    if stamp[i] == k:
                        continue
                    val = _scene_pixel(
                        x, y, bg_level, belt, belt_y0, base, obj, act, n_act, cx, cy, cs, sn, spr_int, spr_alpha
                    )
                    img[i] = val
                    stamp[i] = k
                    n_out = pixel_sample(
                        i,
                        math.log(val + dark),
                        t,
                        h_max,
                        e_max,
                        st_u,
                        st_y,
                        st_r,
                        st_ts,
                        st_tl,
                        st_n,
                        c_on,
                        c_off,
                        tau_us,
                        refractory_us,
                        jitter_us,
                        seed,
                        out_t,
                        out_i,
                        out_p,
                        n_out,
                    )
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
