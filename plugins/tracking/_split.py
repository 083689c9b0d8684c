"""Split a cluster that holds several objects into the connected components of its event image.

Mean-shift at a bandwidth that keeps one ring-shaped bean single-moded finds one
mode between two beans that lie side by side, and the extent pass then measures
both as one object. When a cluster's measured extent is larger than one object
can be (``object_px``), its events are binned on a fine grid inside the extent
box and the occupied cells are grouped into 8-connected components. Components
whose union still fits one object (the leading and trailing arcs of one moving
outline) are joined again; each remaining group with enough events becomes a
measurement of its own, centred on the midpoint of its robust extent.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from ._density import _robust_bounds

#: Side of the cells of the component image (px): fine enough that a gap of two pixels between
#: two beans stays empty, coarse enough that one outline's events touch each other.
SPLIT_CELL = 1
#: Extra pixels around the measured extent box (the percentile extent cuts each side a little).
BOX_PAD = 4
#: Most objects one cluster is split into.
MAX_PARTS = 4


@numba.njit(cache=True, nogil=True)
def _components(img, label):
    """Label the 8-connected components of ``img > 0`` in ``label`` (-1 elsewhere); return their number."""
    ny, nx = img.shape
    stack = np.empty(ny * nx, np.int64)
    n = 0
    for cy in range(ny):
        for cx in range(nx):
            if img[cy, cx] == 0 or label[cy, cx] >= 0:
                continue
            label[cy, cx] = n
            top = 0
            stack[0] = cy * nx + cx
            top = 1
            while top > 0:
                top -= 1
                qy = stack[top] // nx
                qx = stack[top] - qy * nx
                for dy in range(-1, 2):
                    for dx in range(-1, 2):
                        yy = qy + dy
                        xx = qx + dx
                        if 0 <= yy < ny and 0 <= xx < nx and img[yy, xx] > 0 and label[yy, xx] < 0:
                            label[yy, xx] = n
                            stack[top] = yy * nx + xx
                            top += 1
            n += 1
    return n


@numba.njit(cache=True, nogil=True)
def _nearest(cen, px, py):
    """Index of the centre nearest to ``(px, py)``."""
    best = 0
    bd = math.inf
    for s in range(cen.shape[0]):
        d2 = (px - cen[s, 0]) ** 2 + (py - cen[s, 1]) ** 2
        if d2 < bd:
            bd = d2
            best = s
    return best


@numba.njit(cache=True, nogil=True)
def split_clusters(x, y, t, t_end, cen, age, half, object_px, min_part, pct):
    """Measurements ``(centres, ages, half sides)`` with every oversized cluster split into its objects.

    A cluster whose extent (``2 * half``) exceeds ``object_px`` on either axis is
    split when at least two groups of components, each fitting one object and
    holding ``min_part`` events or more, are found; otherwise it stays as it is.
    Only events nearer to this cluster's centre than to any other count for it.
    ``pct`` is the extent percentile of :func:`~._density.extent_centres`.
    """
    m = cen.shape[0]
    oc = np.empty((m * MAX_PARTS, 2))
    oa = np.empty(m * MAX_PARTS)
    oh = np.empty((m * MAX_PARTS, 2))
    k = 0
    C = SPLIT_CELL
    for s in range(m):
        if 2.0 * half[s, 0] <= object_px and 2.0 * half[s, 1] <= object_px:
            oc[k] = cen[s]
            oa[k] = age[s]
            oh[k] = half[s]
            k += 1
            continue
        x0 = int(math.floor(cen[s, 0] - half[s, 0])) - BOX_PAD
        y0 = int(math.floor(cen[s, 1] - half[s, 1])) - BOX_PAD
        x1 = int(math.ceil(cen[s, 0] + half[s, 0])) + BOX_PAD
        y1 = int(math.ceil(cen[s, 1] + half[s, 1])) + BOX_PAD
        nx = (x1 - x0) // C + 1
        ny = (y1 - y0) // C + 1
        img = np.zeros((ny, nx), np.int64)
        for i in range(x.shape[0]):
            xi = np.int64(x[i])
            yi = np.int64(y[i])
            if x0 <= xi <= x1 and y0 <= yi <= y1 and _nearest(cen, float(xi), float(yi)) == s:
                img[(yi - y0) // C, (xi - x0) // C] += 1
        label = np.full((ny, nx), -1, np.int64)
        nc = _components(img, label)
        count = np.zeros(nc, np.int64)
        bb = np.empty((nc, 4), np.int64)  # cell bounds x0, x1, y0, y1
        bb[:, 0] = nx
        bb[:, 1] = -1
        bb[:, 2] = ny
        bb[:, 3] = -1
        for cy in range(ny):
            for cx in range(nx):
                c = label[cy, cx]
                if c >= 0:
                    count[c] += img[cy, cx]
                    bb[c, 0] = min(bb[c, 0], cx)
                    bb[c, 1] = max(bb[c, 1], cx)
                    bb[c, 2] = min(bb[c, 2], cy)
                    bb[c, 3] = max(bb[c, 3], cy)
        # the largest components first found the groups; each further one joins the first group
        # it still fits one object with (the arcs of one outline), else it founds its own
        order = np.argsort(-count)
        group = np.full(nc, -1, np.int64)
        gb = np.empty((nc, 4), np.int64)
        gn = np.zeros(nc, np.int64)
        ng = 0
        lim = object_px / C
        for oi in range(nc):
            c = order[oi]
            for g in range(ng):
                ux = max(gb[g, 1], bb[c, 1]) - min(gb[g, 0], bb[c, 0]) + 1
                uy = max(gb[g, 3], bb[c, 3]) - min(gb[g, 2], bb[c, 2]) + 1
                if ux <= lim and uy <= lim:
                    group[c] = g
                    gb[g, 0] = min(gb[g, 0], bb[c, 0])
                    gb[g, 1] = max(gb[g, 1], bb[c, 1])
                    gb[g, 2] = min(gb[g, 2], bb[c, 2])
                    gb[g, 3] = max(gb[g, 3], bb[c, 3])
                    gn[g] += count[c]
                    break
            if group[c] < 0 and ng < nc:
                group[c] = ng
                gb[ng] = bb[c]
                gn[ng] = count[c]
                ng += 1
        big = 0
        for g in range(ng):
            if gn[g] >= min_part:
                big += 1
        if big < 2:
            oc[k] = cen[s]
            oa[k] = age[s]
            oh[k] = half[s]
            k += 1
            continue
        # each big group's robust extent from its own events
        span_x = x1 - x0 + 1
        span_y = y1 - y0 + 1
        hx = np.zeros((ng, span_x), np.int64)
        hy = np.zeros((ng, span_y), np.int64)
        ha = np.zeros(ng)
        for i in range(x.shape[0]):
            xi = np.int64(x[i])
            yi = np.int64(y[i])
            if x0 <= xi <= x1 and y0 <= yi <= y1:
                c = label[(yi - y0) // C, (xi - x0) // C]
                if c >= 0 and img[(yi - y0) // C, (xi - x0) // C] > 0:
                    g = group[c]
                    if gn[g] >= min_part:
                        hx[g, xi - x0] += 1
                        hy[g, yi - y0] += 1
                        ha[g] += t_end - t[i]
        done = 0
        for g in range(ng):
            if gn[g] < min_part or done >= MAX_PARTS:
                continue
            tot = hx[g].sum()
            a, b = _robust_bounds(hx[g], x0, tot, pct)
            oc[k, 0] = 0.5 * (a + b)
            oh[k, 0] = 0.5 * (b - a)
            a, b = _robust_bounds(hy[g], y0, tot, pct)
            oc[k, 1] = 0.5 * (a + b)
            oh[k, 1] = 0.5 * (b - a)
            oa[k] = ha[g] / tot
            k += 1
            done += 1
    return oc[:k].copy(), oa[:k].copy(), oh[:k].copy()
