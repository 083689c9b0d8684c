"""Numba kernels of the mean-shift tracker: binning a packet, seeding, mean-shift on the bins.

Mean-shift runs on a grid of small cells instead of on raw events: each event is
binned once per packet (with its temporal weight), and the iterations then visit
only the cells near each mode. That keeps the per-event cost at one pass however
many seeds and iterations there are.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from evsort.inspection.numba_cache import drop_stale_cache

from . import _layout
from ._layout import (
    PBLOCK,
    PBW,
    PCELL,
    PEXCLUDE,
    PEXT,
    PH,
    PMAXIT,
    PMERGE,
    PMINEV,
    PRADIUS,
    PSEEDMIN,
    PSPLIT,
    PTSCALE,
    PW,
    Measurements,
)

#: Rows of the density grid: one row per quantity, one column per cell (flat ``cy * gw + cx``).
G_N, G_W, G_WX, G_WY, G_WT = range(5)
GROWS = 5


@numba.njit(cache=True, nogil=True)
def time_weight_table(time_scale_us, n):
    """Temporal kernel weight ``exp(-0.5 * (age / time_scale_us)**2)`` for whole-µs ages ``0 .. n-1``.

    Ages within a packet are whole µs, so the tracker builds this table once per
    configuration instead of calling ``exp`` for every age of every packet.
    """
    inv = 1.0 / time_scale_us
    lut = np.empty(n)
    for d in range(n):
        a = d * inv
        lut[d] = math.exp(-0.5 * a * a)
    return lut


def cell_table(width: int, height: int, cell: int) -> np.ndarray:
    """Cell column of each pixel column, then cell row of each pixel row (``x // cell``, ``y // cell``).

    A table lookup instead of two integer divisions per event (a division costs
    tens of cycles; a float multiply and conversion, measured, a third more than
    the lookup from a table that stays in L1).
    """
    return np.concatenate([np.arange(width) // cell, np.arange(height) // cell]).astype(np.int64)


@numba.njit(cache=True, nogil=True)
def bin_packet(x, y, t, t_end, tables, gw, with_age):
    """Accumulate a packet onto the (zeroed) cell grid of ``tables``; return how many cells it touched.

    ``tables`` is the tracker's :class:`~._layout.PacketTables`; its parameter
    vector gives the sensor size and the time scale. Each event's weight is
    ``exp(-0.5 * ((t_end - t) / time_scale_us)**2)`` — the temporal part of the
    paper's kernel over ``(x, y, w·(t_end − t))`` — read from
    ``tables.time_weights`` (see :func:`time_weight_table`) for ages it covers.
    ``tables.cell_of`` is the :func:`cell_table` of the grid, ``gw`` its width in
    cells. Per cell, ``tables.grid`` collects the event count (row ``G_N``),
    weight sum (``G_W``), weighted x/y sums (``G_WX``/``G_WY``) and, with
    ``with_age``, the weighted age sum (``G_WT``, µs before ``t_end``).
    ``tables.touched`` receives the flat index of each cell the packet reached,
    so that only those are read and zeroed afterwards (:func:`occupied_cells`).
    """
    P, lut, cell_of, grid, touched = tables
    width = int(P[PW])
    height = int(P[PH])
    time_scale_us = P[PTSCALE]
    inv = 1.0 / time_scale_us
    nl = lut.shape[0]
    k = 0
    for i in range(x.shape[0]):
        xi = np.int64(x[i])
        yi = np.int64(y[i])
        if xi >= width or yi >= height:
            continue
        c = cell_of[width + yi] * gw + cell_of[xi]
        age = t_end - t[i]
        dt = float(age)
        wi = lut[age] if 0 <= age < nl else math.exp(-0.5 * (dt * inv) ** 2)
        if grid[G_N, c] == 0.0:
            touched[k] = c
            k += 1
        grid[G_N, c] += 1.0
        grid[G_W, c] += wi
        grid[G_WX, c] += wi * xi
        grid[G_WY, c] += wi * yi
        if with_age:
            grid[G_WT, c] += wi * dt
    return k


@numba.njit(cache=True, nogil=True)
def merge_modes(modes, dist):
    """Greedy merge of modes closer than ``dist`` (keeps the first: a track's own seed comes first)."""
    keep = np.empty_like(modes)
    k = 0
    d2 = dist * dist
    for i in range(modes.shape[0]):
        ok = True
        for j in range(k):
            if (modes[i, 0] - keep[j, 0]) ** 2 + (modes[i, 1] - keep[j, 1]) ** 2 <= d2:
                ok = False
                break
        if ok:
            keep[k] = modes[i]
            k += 1
    return keep[:k].copy()


@numba.njit(cache=True, nogil=True)
def _hist_rank(h, lo, r):
    """Value of rank ``r`` (0-based) among integer samples histogrammed in ``h`` (bin i holds value lo + i)."""
    c = 0
    for i in range(h.shape[0]):
        c += h[i]
        if c > r:
            return lo + i
    return lo + h.shape[0] - 1


@numba.njit(cache=True, nogil=True)
def _hist_percentile(h, lo, total, q):
    """``q``-th percentile (0–100) of the histogrammed samples, linearly interpolated as numpy does."""
    pos = q / 100.0 * (total - 1)
    r = int(math.floor(pos))
    a = _hist_rank(h, lo, r)
    b = _hist_rank(h, lo, min(r + 1, total - 1))
    return a + (pos - r) * (b - a)


@numba.njit(cache=True, nogil=True)
def extent_centres(x, y, t, t_end, modes, radius_px, pct, chord_axis):
    """Centre of each cluster as the midpoint of its robust extent, its events' mean age, and the extent's half sides.

    The ``pct`` and ``100 - pct`` percentiles of the events' x and y within
    ``radius_px`` of the mode bound the object; their midpoint is its geometric
    centre whatever the texture inside (rotating rings, dots) does to the
    events' centroid. Each event counts for the nearest mode only (objects
    side by side), all modes in one pass. Coordinates are whole pixels, so the percentiles come
    from a histogram — one pass, no sorting.

    With ``chord_axis`` 0 (motion mostly along x) or 1 (along y) the centre is
    instead the centroid of the silhouette, measured from its chords along the
    motion: a moving object's leading and trailing edges both fire, so on each
    line of pixels along the motion (row or column) the first and last event
    bound the silhouette's chord there (clipped to the robust extent). The
    silhouette's centroid is the chord-length-weighted mean of the chords'
    midpoints and positions — unlike the extent midpoint, it does not move with
    a bent or lopsided outline. ``-1`` keeps the extent midpoint. The half sides
    stay the extent's either way.
    """
    m = modes.shape[0]
    out = modes.copy()
    age = np.zeros(m)
    half = np.zeros((m, 2))
    if m == 0:
        return out, age, half
    r2 = radius_px * radius_px
    span = int(2 * radius_px) + 3
    # one flat histogram per axis, mode s at [s * span, (s + 1) * span)
    hx = np.zeros(m * span, np.int64)
    hy = np.zeros(m * span, np.int64)
    mx = np.empty(m)
    my = np.empty(m)
    lox = np.empty(m, np.int64)
    loy = np.empty(m, np.int64)
    for s in range(m):
        mx[s] = modes[s, 0]
        my[s] = modes[s, 1]
        lox[s] = int(math.floor(mx[s] - radius_px)) - 1 - s * span
        loy[s] = int(math.floor(my[s] - radius_px)) - 1 - s * span
    bx0 = mx.min() - radius_px - 1
    bx1 = mx.max() + radius_px + 1
    by0 = my.min() - radius_px - 1
    by1 = my.max() + radius_px + 1
    # the times are summed per x bin as well, and a cluster's count and age sum are totals over its
    # bins afterwards: a running sum per cluster would chain every event's update through memory
    ha = np.zeros(m * span, np.int64)
    # the first and last event along the motion on each line across it (row for chord_axis 0,
    # column for 1), indexed like the histogram of the across coordinate
    cmin = np.full(m * span if chord_axis >= 0 else 0, np.iinfo(np.int64).max, np.int64)
    cmax = np.full(m * span if chord_axis >= 0 else 0, np.iinfo(np.int64).min, np.int64)
    # one pass for all clusters: each event goes to the nearest mode within the radius. One cluster
    # has a pass of its own and two their own test, with the modes in registers (nine packets in ten):
    # the same counts as the loop over the modes, a third less time per pass (measured)
    if m == 1:
        mx0 = mx[0]
        my0 = my[0]
        for i in range(x.shape[0]):
            xi = np.int64(x[i])
            yi = np.int64(y[i])
            # within the radius implies within the box around it
            if (float(xi) - mx0) ** 2 + (float(yi) - my0) ** 2 <= r2:
                _count_event(xi, yi, t[i], lox[0], loy[0], hx, hy, ha, cmin, cmax, chord_axis)
    else:
        mx0 = mx[0]
        my0 = my[0]
        mx1 = mx[1]
        my1 = my[1]
        for i in range(x.shape[0]):
            xi = np.int64(x[i])
            yi = np.int64(y[i])
            fx = float(xi)
            fy = float(yi)
            if fx < bx0 or fx > bx1 or fy < by0 or fy > by1:
                continue
            if m == 2:
                d0 = (fx - mx0) ** 2 + (fy - my0) ** 2
                d1 = (fx - mx1) ** 2 + (fy - my1) ** 2
                # a tie goes to the later mode, as in the loop over the modes
                best = 1 if d1 <= min(d0, r2) else (0 if d0 <= r2 else -1)
            else:
                best = -1
                bd = r2
                for s in range(m):
                    d2 = (fx - mx[s]) ** 2 + (fy - my[s]) ** 2
                    if d2 <= bd:
                        bd = d2
                        best = s
            if best >= 0:
                _count_event(xi, yi, t[i], lox[best], loy[best], hx, hy, ha, cmin, cmax, chord_axis)
    for s in range(m):
        k = hx[s * span : (s + 1) * span].sum()
        if k == 0:
            continue
        xa, xb = _robust_bounds(hx[s * span : (s + 1) * span], lox[s] + s * span, k, pct)
        out[s, 0] = 0.5 * (xa + xb)
        half[s, 0] = 0.5 * (xb - xa)
        ya, yb = _robust_bounds(hy[s * span : (s + 1) * span], loy[s] + s * span, k, pct)
        out[s, 1] = 0.5 * (ya + yb)
        half[s, 1] = 0.5 * (yb - ya)
        age[s] = (k * t_end - ha[s * span : (s + 1) * span].sum()) / k  # the ages' sum, in whole µs
        if chord_axis >= 0:
            # the lines across: every one of the object's own (outliers left out, no percentile cut)
            if chord_axis == 0:
                lo = loy[s]
                across = _robust_bounds(hy[s * span : (s + 1) * span], loy[s] + s * span, k, 0.0)
            else:
                lo = lox[s]
                across = _robust_bounds(hx[s * span : (s + 1) * span], lox[s] + s * span, k, 0.0)
            chord_centre(cmin, cmax, lo, (xa, xb, ya, yb), across, out[s], half[s], chord_axis)
    return out, age, half


@numba.njit(cache=True, nogil=True)
def _count_event(xi, yi, ti, lo_x, lo_y, hx, hy, ha, cmin, cmax, chord_axis):
    """Count the event at pixel ``(xi, yi)``, time ``ti`` in one cluster's bins of :func:`extent_centres`' x, y
    and time-sum histograms (bin 0 at ``lo_x``/``lo_y``) and its line's first and last event along the motion
    (``chord_axis`` 0: x, 1: y, -1: none).

    The arrays are separate arguments: a tuple of them, unpacked per event, costs reference counting on
    every event (the pass ran 1.6× slower, measured); LLVM inlines this call.
    """
    ix = xi - lo_x
    iy = yi - lo_y
    hx[ix] += 1
    hy[iy] += 1
    ha[ix] += ti
    if chord_axis == 0:
        cmin[iy] = min(cmin[iy], xi)
        cmax[iy] = max(cmax[iy], xi)
    elif chord_axis == 1:
        cmin[ix] = min(cmin[ix], yi)
        cmax[ix] = max(cmax[ix], yi)


@numba.njit(cache=True, nogil=True)
def chord_centre(cmin, cmax, lo, bounds, across, centre, half, axis):
    """Silhouette centroid from its chords along the motion (see :func:`extent_centres`), written into ``centre``
    (``axis`` 0: chords along x on rows, 1: along y on columns); left as it is when no chord is found.

    ``cmin``/``cmax`` hold each line's first and last event along the motion at index ``line - lo``;
    ``bounds`` is the robust extent ``(x0, x1, y0, y1)``, each chord is clipped to it along the motion;
    the lines ``across[0] .. across[1]`` count. Those are all of the object's lines, not the percentile's:
    the flank of an object parallel to the motion fires little but bounds its longest chords, and a
    percentile would cut them away. A chord of whole pixels ``a .. b`` is ``b - a + 1`` long. ``half`` grows
    so that the box ``centre ± half`` still covers the whole extent (partition and seeding read that box).
    """
    xa, xb, ya, yb = bounds
    across_a, across_b = across
    if axis == 0:
        along_a, along_b = xa, xb
    else:
        along_a, along_b = ya, yb
    sw = 0.0
    s_along = 0.0
    s_across = 0.0
    for line in range(int(math.ceil(across_a)), int(math.floor(across_b)) + 1):
        i = line - lo
        if cmax[i] < cmin[i]:
            continue
        a = max(float(cmin[i]), along_a)
        b = min(float(cmax[i]), along_b)
        if b < a:
            continue
        w = b - a + 1.0
        sw += w
        s_along += w * 0.5 * (a + b)
        s_across += w * line
    if sw > 0.0:
        centre[axis] = s_along / sw
        centre[1 - axis] = s_across / sw
    half[0] = max(xb - centre[0], centre[0] - xa)
    half[1] = max(yb - centre[1], centre[1] - ya)


@numba.njit(cache=True, nogil=True)
def _robust_midpoint(h, lo, total, pct):
    """Midpoint of the ``pct`` and ``100 - pct`` percentiles of histogrammed coordinates (:func:`_robust_bounds`)."""
    a, b = _robust_bounds(h, lo, total, pct)
    return 0.5 * (a + b)


@numba.njit(cache=True, nogil=True)
def _robust_bounds(h, lo, total, pct):
    """The ``pct`` and ``100 - pct`` percentiles of histogrammed pixel coordinates, outliers left out.

    A group of bins cut off from the rest by an empty gap (at least 4 px and 8 mean
    spacings of the events) and holding under a third of the events is another
    object's edge or stray noise, not part of this object: it is dropped before
    the percentiles. A convex object's outline covers its whole extent in
    projection, so its own events leave no such gap.
    """
    first = 0
    while h[first] == 0:
        first += 1
    last = h.shape[0] - 1
    while h[last] == 0:
        last -= 1
    gap = max(4, int(math.ceil(8.0 * (last - first + 1) / total)))
    # groups of occupied bins separated by gaps; keep the most populated one
    best_a, best_b, best_n = first, last, -1
    a = first
    n = 0
    empty = 0
    for i in range(first, last + 2):
        v = h[i] if i <= last else 0
        if v == 0 and i <= last:
            empty += 1
            continue
        if empty >= gap or i > last:
            # the group a .. (i - empty - 1) is complete
            if n > best_n:
                best_a, best_b, best_n = a, i - empty - 1, n
            a = i
            n = 0
        empty = 0
        n += v
    if 3 * (total - best_n) >= total:  # the cut-off part is not small: keep everything
        best_a, best_b, best_n = first, last, total
    seg = h[best_a : best_b + 1]
    return _hist_percentile(seg, lo + best_a, best_n, pct), _hist_percentile(seg, lo + best_a, best_n, 100.0 - pct)


@numba.njit(cache=True, nogil=True)
def _inside_any(px, py, preds, half, n, margin, exclude_px):
    """Whether ``(px, py)`` lies within a tracked object: inside the box of one of the first ``n`` ``preds``.

    The box has the half sides ``half`` of the object's last measured extent
    plus ``margin``; an object measured without extent (centroid measurement,
    or not yet) is a disc of radius ``exclude_px``.
    """
    ex2 = exclude_px * exclude_px
    for j in range(n):
        dx = px - preds[j, 0]
        dy = py - preds[j, 1]
        if half[j, 0] > 0.0:
            if abs(dx) <= half[j, 0] + margin and abs(dy) <= half[j, 1] + margin:
                return True
        elif dx * dx + dy * dy <= ex2:
            return True
    return False


@numba.njit(cache=True, nogil=True)
def detect(x, y, t, t_end, tables, preds, pred_half, chord_axis):
    """One packet's measurements: bin, seed (tracks' predictions first, then density peaks), mean-shift, merge, support.

    ``t_end`` is the packet's end (whole µs); ``tables`` the tracker's
    :class:`~._layout.PacketTables` (its grid is zero on entry and on return).
    Returns the :class:`~._layout.Measurements`: centres ``(m, 2)`` of clusters
    with at least ``min_events`` events within ``radius_px``, their mean age (µs
    before ``t_end``) and the half sides of their extent (0 for centroid
    measurements).
    With ``extent_pct`` > 0 the centre is the midpoint of the cluster's robust
    extent (see :func:`extent_centres`), or its silhouette's centroid from the
    chords along ``chord_axis`` (0: x, 1: y; -1: the extent midpoint), else its
    kernel-weighted centroid.

    ``pred_half`` holds the half sides of each track's last extent. With
    ``split`` (touching objects), a track's prediction is its mode as it
    stands — no mean-shift can carry it onto a touching neighbour, and the
    extent pass measures the centre from there, each event going to the
    nearest object — and new objects are seeded wherever no tracked object's
    last extent reaches. Without it, every seed climbs by mean-shift and new
    objects are seeded beyond ``exclude_px`` of every prediction.

    ``tables.params`` is the tracker's :data:`~._layout.PARAMS` vector (sensor
    size, cell, kernel, seeding, support and extent settings).
    """
    P, _, _, grid, touched = tables  # unpacked: a plain tuple in the same field order serves as well
    width = int(P[PW])
    height = int(P[PH])
    cell = int(P[PCELL])
    bandwidth = P[PBW]
    block = int(P[PBLOCK])
    seed_min = int(P[PSEEDMIN])
    exclude_px = P[PEXCLUDE]
    merge_px = P[PMERGE]
    radius_px = P[PRADIUS]
    min_events = int(P[PMINEV])
    max_iter = int(P[PMAXIT])
    extent_pct = P[PEXT]
    split = P[PSPLIT] != 0.0
    gw = (width + cell - 1) // cell
    gh = (height + cell - 1) // cell
    # the weighted age of the cells serves the centroid measurement only (the extent one times
    # its events itself)
    k = bin_packet(x, y, t, t_end, tables, gw, extent_pct <= 0)
    cn, cw, cpx, cpy, cwt, ccx, ccy = occupied_cells(grid, touched, k, gw)
    dens = density_seeds(cn, ccx, ccy, gw, gh, block, seed_min)
    # the tracks in view, in slot order
    pv = np.empty((preds.shape[0], 2))
    hv = np.zeros((preds.shape[0], 2))
    npv = 0
    for i in range(preds.shape[0]):
        if 0 <= preds[i, 0] < width and 0 <= preds[i, 1] < height:
            pv[npv] = preds[i]
            if split:
                hv[npv] = pred_half[i]
            npv += 1
    seeds = np.empty((npv + dens.shape[0], 2))
    m = 0
    if not split:
        seeds[:npv] = pv[:npv]
        m = npv
    for i in range(dens.shape[0]):
        sx = dens[i, 0] * cell
        sy = dens[i, 1] * cell
        if not _inside_any(sx, sy, pv, hv, npv, 0.0, exclude_px):
            seeds[m, 0] = sx
            seeds[m, 1] = sy
            m += 1
    if m == 0 and (not split or npv == 0):
        return Measurements(np.empty((0, 2)), np.empty(0), np.empty((0, 2)))
    # the mode only has to find the object: the extent pass then measures its centre exactly
    modes = mean_shift(cw, cpx, cpy, seeds[:m], bandwidth, max_iter, 0.5)
    modes = merge_modes(modes, merge_px)
    if split:
        # the tracks first (of two closer than merge_px, one object tracked twice, the older slot
        # stays), then the new modes no tracked object's extent reaches
        both = np.empty((npv + modes.shape[0], 2))
        nb = 0
        m2 = merge_px * merge_px
        for i in range(npv):
            dup = False
            for j in range(nb):
                if (pv[i, 0] - both[j, 0]) ** 2 + (pv[i, 1] - both[j, 1]) ** 2 <= m2:
                    dup = True
                    break
            if not dup:
                both[nb] = pv[i]
                nb += 1
        for i in range(modes.shape[0]):
            if not _inside_any(modes[i, 0], modes[i, 1], pv, hv, npv, 0.0, exclude_px):
                both[nb] = modes[i]
                nb += 1
        modes = both[:nb]
    count, cen, age = support(cn, cw, cpx, cpy, cwt, ccx, ccy, modes, float(cell), radius_px)
    ok = count >= min_events
    if extent_pct > 0:
        # twice: the second pass is centred on the first one's estimate, so a mode that sat
        # off-centre (on a ring-shaped object's rim) still gets the whole object
        first = modes[ok].copy()
        if not split:
            centre_on_predictions(first, preds, bandwidth)
        cen2, age2, half2 = extent_centres(x, y, t, t_end, first, radius_px, extent_pct, chord_axis)
        moved = 0.0
        for s in range(first.shape[0]):
            moved = max(moved, abs(cen2[s, 0] - first[s, 0]) + abs(cen2[s, 1] - first[s, 1]))
        if moved < 2.0:
            return Measurements(cen2, age2, half2)
        cen3, age3, half3 = extent_centres(x, y, t, t_end, cen2, radius_px, extent_pct, chord_axis)
        return Measurements(cen3, age3, half3)
    return Measurements(cen[ok].copy(), age[ok].copy(), np.zeros((int(ok.sum()), 2)))


@numba.njit(cache=True, nogil=True)
def centre_on_predictions(modes, preds, max_px):
    """Replace each mode by the nearest track prediction within ``max_px`` (each prediction used once), in place.

    A mode sits where the events are densest, which on a ring-shaped or textured
    object is off its centre; a track's prediction is usually within a pixel of
    the centre. Starting the extent pass there spares the second pass most of
    the time (see :func:`detect`).
    """
    m = modes.shape[0]
    taken = np.zeros(m, np.bool_)
    lim = max_px * max_px
    for i in range(preds.shape[0]):
        px = preds[i, 0]
        py = preds[i, 1]
        if not (px == px):  # dead slot (NaN)
            continue
        best = -1
        bd = lim
        for s in range(m):
            d2 = (modes[s, 0] - px) ** 2 + (modes[s, 1] - py) ** 2
            if not taken[s] and d2 <= lim and (best < 0 or d2 < bd):  # ties: the first mode
                bd = d2
                best = s
        if best >= 0:
            taken[best] = True
            modes[best, 0] = px
            modes[best, 1] = py


@numba.njit(cache=True, nogil=True)
def density_seeds(cn, ccx, ccy, gw, gh, block, min_count):
    """Centres (in cells) of ``block``×``block`` cell blocks holding ≥ ``min_count`` events that are local maxima.

    ``cn``/``ccx``/``ccy`` are the occupied cells (count, column, row) of a
    ``gw``×``gh`` grid; seeds come out in raster order of their blocks.
    """
    bh = (gh + block - 1) // block
    bw = (gw + block - 1) // block
    s = np.zeros((bh, bw), np.int64)
    for j in range(cn.shape[0]):
        s[int(ccy[j]) // block, int(ccx[j]) // block] += cn[j]
    out = np.empty((bh * bw, 2), np.float64)
    k = 0
    for by in range(bh):
        for bx in range(bw):
            v = s[by, bx]
            if v < min_count:
                continue
            best = True
            for dy in range(-1, 2):
                for dx in range(-1, 2):
                    yy = by + dy
                    xx = bx + dx
                    if (dy != 0 or dx != 0) and 0 <= yy < bh and 0 <= xx < bw:
                        if s[yy, xx] > v or (s[yy, xx] == v and (yy * bw + xx) < (by * bw + bx)):
                            best = False
            if best:
                out[k, 0] = (bx + 0.5) * block - 0.5
                out[k, 1] = (by + 0.5) * block - 0.5
                k += 1
    return out[:k]


@numba.njit(cache=True, nogil=True)
def occupied_cells(grid, touched, k, gw):
    """The packet's non-empty cells as flat arrays, zeroing them in ``grid`` for the next packet.

    Returns count, weight, weighted centroid (x, y), weighted age sum and the
    cell's column and row, one entry per touched cell.
    """
    cn = np.empty(k, np.int64)
    cw = np.empty(k)
    cpx = np.empty(k)
    cpy = np.empty(k)
    cwt = np.empty(k)
    ccx = np.empty(k)
    ccy = np.empty(k)
    for j in range(k):
        c = touched[j]
        cy = c // gw
        cx = c - cy * gw
        w = grid[G_W, c]
        cn[j] = np.int64(grid[G_N, c])
        cw[j] = w
        cpx[j] = grid[G_WX, c] / w if w > 0 else cx
        cpy[j] = grid[G_WY, c] / w if w > 0 else cy
        cwt[j] = grid[G_WT, c]
        ccx[j] = cx
        ccy[j] = cy
        for r in range(GROWS):
            grid[r, c] = 0.0
    return cn, cw, cpx, cpy, cwt, ccx, ccy


@numba.njit(cache=True, nogil=True, inline="always")
def _exp_neg(a):
    """``exp(-a)`` for ``0 <= a <= 4.5`` to within 3e-15 relative, in plain arithmetic.

    ``exp(-a) = exp(-a/8)**8`` with ``exp(-a/8)`` from its Taylor series to the
    15th power (the remainder is below 1e-16 on ``[0, 0.5625]``). Unlike a call
    to libm this vectorises, so a mean-shift iteration over the cells runs several
    cells at a time.
    """
    x = -0.125 * a
    p = 1.0 / 1307674368000.0
    p = p * x + 1.0 / 87178291200.0
    p = p * x + 1.0 / 6227020800.0
    p = p * x + 1.0 / 479001600.0
    p = p * x + 1.0 / 39916800.0
    p = p * x + 1.0 / 3628800.0
    p = p * x + 1.0 / 362880.0
    p = p * x + 1.0 / 40320.0
    p = p * x + 1.0 / 5040.0
    p = p * x + 1.0 / 720.0
    p = p * x + 1.0 / 120.0
    p = p * x + 1.0 / 24.0
    p = p * x + 1.0 / 6.0
    p = p * x + 0.5
    p = p * x + 1.0
    p = p * x + 1.0
    p = p * p
    p = p * p
    return p * p


@numba.njit(cache=True, nogil=True, fastmath={"reassoc", "contract"})
def _kernel_sums(px, py, w, n, mx, my, inv2, cut2):
    """Gaussian-kernel weight sum and weighted x/y sums of the first ``n`` cells around ``(mx, my)``.

    Cells beyond ``sqrt(cut2)`` (3σ) weigh 0. Branch-free and allowed to reorder the
    sums (``fastmath`` reassoc), so it vectorises; the reordering changes the sums
    in the last bits only.
    """
    sw = 0.0
    sx = 0.0
    sy = 0.0
    lim = 4.5  # cut2 * inv2: the argument at 3σ
    for j in range(n):
        d2 = (px[j] - mx) ** 2 + (py[j] - my) ** 2
        k = w[j] * _exp_neg(min(d2 * inv2, lim)) * (d2 <= cut2)
        sw += k
        sx += k * px[j]
        sy += k * py[j]
    return sw, sx, sy


@numba.njit(cache=True, nogil=True)
def mean_shift(cw, cpx, cpy, seeds_px, sigma_px, max_iter, tol_px):
    """Move each seed (pixels) uphill over the occupied cells with a Gaussian kernel of ``sigma_px``.

    Cells further than 3σ are skipped; visiting only occupied cells keeps an
    iteration's cost at the packet's footprint, not the kernel's area. The cells
    a seed can reach (6σ) are copied next to each other first, so the iterations
    read contiguous arrays.
    """
    out = seeds_px.copy()
    inv2 = 1.0 / (2.0 * sigma_px * sigma_px)
    cut2 = 9.0 * sigma_px * sigma_px
    nc = cw.shape[0]
    npx = np.empty(nc)
    npy = np.empty(nc)
    nw = np.empty(nc)
    reach2 = 36.0 * sigma_px * sigma_px  # cells a seed can reach while it climbs (6σ)
    for s in range(seeds_px.shape[0]):
        mx = seeds_px[s, 0]
        my = seeds_px[s, 1]
        nn = 0
        for j in range(nc):
            if (cpx[j] - mx) ** 2 + (cpy[j] - my) ** 2 <= reach2:
                npx[nn] = cpx[j]
                npy[nn] = cpy[j]
                nw[nn] = cw[j]
                nn += 1
        for _ in range(max_iter):
            sw, sx, sy = _kernel_sums(npx, npy, nw, nn, mx, my, inv2, cut2)
            if sw <= 0.0:
                break
            nx = sx / sw
            ny = sy / sw
            moved = abs(nx - mx) + abs(ny - my)
            mx = nx
            my = ny
            if moved < tol_px:
                break
        out[s, 0] = mx
        out[s, 1] = my
    return out


@numba.njit(cache=True, nogil=True)
def support(cn, cw, cpx, cpy, cwt, ccx, ccy, modes_px, cell, radius_px):
    """Per mode: events in cells whose centre lies within ``radius_px``, their weighted centroid and mean age (µs
    before t_end)."""
    m = modes_px.shape[0]
    count = np.zeros(m, np.int64)
    cen = np.zeros((m, 2), np.float64)
    age = np.zeros(m, np.float64)
    r2 = radius_px * radius_px
    nc = cn.shape[0]
    px = np.empty(nc)  # cell centres in pixels
    py = np.empty(nc)
    for j in range(nc):
        px[j] = (ccx[j] + 0.5) * cell - 0.5
        py[j] = (ccy[j] + 0.5) * cell - 0.5
    for s in range(m):
        mx = modes_px[s, 0]
        my = modes_px[s, 1]
        sw = 0.0
        sx = 0.0
        sy = 0.0
        st = 0.0
        c = 0
        for j in range(nc):
            if (px[j] - mx) ** 2 + (py[j] - my) ** 2 > r2:
                continue
            c += cn[j]
            sw += cw[j]
            sx += cw[j] * cpx[j]
            sy += cw[j] * cpy[j]
            st += cwt[j]
        count[s] = c
        if sw > 0:
            cen[s, 0] = sx / sw
            cen[s, 1] = sy / sw
            age[s] = st / sw
        else:
            cen[s, 0] = mx
            cen[s, 1] = my
    return count, cen, age


@numba.njit(cache=True, nogil=True)
def gather_rois(x, y, t, p, t0s, t1s, c0s, c1s, half):
    """Events inside each track's moving ROI, gathered in one pass.

    Track ``k``'s square of half-side ``half`` moves linearly from ``c0s[k]`` at
    ``t0s[k]`` to ``c1s[k]`` at ``t1s[k]``. Returns the gathered columns and the
    offsets (k+1 entries) of each track's slice; an event may go to several tracks.
    """
    m = t0s.shape[0]
    n = x.shape[0]
    cnt = np.zeros(m + 1, np.int64)
    hit = np.zeros((m, n), np.bool_)
    for k in range(m):
        span = float(t1s[k] - t0s[k])
        vx = (c1s[k, 0] - c0s[k, 0]) / span if span > 0 else 0.0
        vy = (c1s[k, 1] - c0s[k, 1]) / span if span > 0 else 0.0
        lo_x = min(c0s[k, 0], c1s[k, 0]) - half
        hi_x = max(c0s[k, 0], c1s[k, 0]) + half
        lo_y = min(c0s[k, 1], c1s[k, 1]) - half
        hi_y = max(c0s[k, 1], c1s[k, 1]) + half
        c = 0
        for i in range(n):
            xi = float(x[i])
            yi = float(y[i])
            if xi < lo_x or xi > hi_x or yi < lo_y or yi > hi_y:
                continue
            dt = min(max(float(t[i] - t0s[k]), 0.0), span)
            if abs(xi - c0s[k, 0] - vx * dt) <= half and abs(yi - c0s[k, 1] - vy * dt) <= half:
                hit[k, i] = True
                c += 1
        cnt[k + 1] = c
    off = np.cumsum(cnt)
    tot = off[m]
    ot = np.empty(tot, t.dtype)
    ox = np.empty(tot, x.dtype)
    oy = np.empty(tot, y.dtype)
    op = np.empty(tot, p.dtype)
    for k in range(m):
        j = off[k]
        for i in range(n):
            if hit[k, i]:
                ot[j] = t[i]
                ox[j] = x[i]
                oy[j] = y[i]
                op[j] = p[i]
                j += 1
    return ot, ox, oy, op, off


# detect reads the parameter constants of _layout.py (see drop_stale_cache)
drop_stale_cache([detect], [_layout.__file__])
