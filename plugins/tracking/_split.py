"""Split a cluster that holds several objects into the connected components of its event image.

Mean-shift at a bandwidth that keeps one ring-shaped bean single-moded finds one
mode between two beans that lie side by side, and the extent pass then measures
both as one object. When a cluster's measured extent is larger than one object
can be (``object_px``), its events are binned on a fine grid inside the extent
box and the occupied cells are grouped into 8-connected components. Components
whose union still fits one object (the leading and trailing arcs of one moving
outline) are joined again; each remaining group with enough events becomes a
measurement of its own, centred on the midpoint of its robust extent. Near the
sensor's edge a moving cluster that fits one object is examined as well: an
object entering right behind a tracked one is cut by the edge, and only its
leading arc lying behind the other's trailing arc tells them apart.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from ._density import _robust_bounds, chord_centre
from ._layout import Measurements

#: Side of the cells of the component image (px): fine enough that a gap of two pixels between
#: two beans stays empty, coarse enough that one outline's events touch each other.
SPLIT_CELL = 1
#: Extra pixels around the measured extent box (the percentile extent cuts each side a little).
BOX_PAD = 4
#: Most objects one cluster is split into.
MAX_PARTS = 4
#: Once the objects move, clusters longer than this share of ``object_px`` and as near the sensor's edge are
#: examined too (see split_clusters).
SPLIT_FROM = 0.5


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
def _measure(hx, hy, age_sum, x0, y0, pct, centre, half):
    """One object's centre and half sides (written into ``centre``/``half``) from the histograms of its events'
    x (from ``x0``) and y (from ``y0``): the robust extent's midpoint and half sides; returns its mean age."""
    tot = hx.sum()
    a, b = _robust_bounds(hx, x0, tot, pct)
    centre[0] = 0.5 * (a + b)
    half[0] = 0.5 * (b - a)
    a, b = _robust_bounds(hy, y0, tot, pct)
    centre[1] = 0.5 * (a + b)
    half[1] = 0.5 * (b - a)
    return age_sum / tot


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
def _leads(gsx, gsy, gcn, csx, csy, cn, cpol, lead, slack):
    """Whether a component (coordinate sums ``csx``/``csy`` of ``cn`` events, ``cpol`` 1 ON / 0 OFF) may join a
    group (sums and counts per polarity: ON at 0, OFF at 1) without its OFF part leading its ON part.

    Objects moving together with one contrast all have their ON edge on the
    same side (``lead``: unit vector from the trailing to the leading edges).
    A leading arc of one object and the trailing arc of the one in front of
    it, touching, would form a group whose OFF part lies ahead of its ON
    part: refused. So is an ON component that lies behind the group's OFF
    part by more than ``slack`` px along ``lead`` (an OFF component ahead of
    its ON part likewise): a convex object's leading arc lies ahead of its
    trailing arc, so that is the leading arc of an object behind, entering
    while it touches this one (the means of the joined arcs alone would let
    it in when the group's own leading arc holds more events).
    """
    if lead[0] == 0.0 and lead[1] == 0.0:
        return True
    on_x = gsx[0]
    on_y = gsy[0]
    on_n = gcn[0]
    off_x = gsx[1]
    off_y = gsy[1]
    off_n = gcn[1]
    if cn > 0:
        mx = csx / cn
        my = csy / cn
        if cpol == 1 and off_n > 0 and (mx - off_x / off_n) * lead[0] + (my - off_y / off_n) * lead[1] < -slack:
            return False
        if cpol == 0 and on_n > 0 and (mx - on_x / on_n) * lead[0] + (my - on_y / on_n) * lead[1] > slack:
            return False
    if cpol == 1:
        on_x += csx
        on_y += csy
        on_n += cn
    else:
        off_x += csx
        off_y += csy
        off_n += cn
    if on_n == 0 or off_n == 0:
        return True
    dx = on_x / on_n - off_x / off_n
    dy = on_y / on_n - off_y / off_n
    return dx * lead[0] + dy * lead[1] > 0.0


@numba.njit(cache=True, nogil=True)
def _entering_behind(gsx, gsy, gcn, gn, ng, min_part, lead):
    """Whether the big groups (``gn`` >= ``min_part``) of a cluster that fits one object are one whole object and,
    behind it along ``lead``, only leading arcs (at least 1 - :data:`CHORD_BOTH_EDGES` of their events ON): objects
    entering the view behind it, cut by the sensor's edge. Groups: coordinate sums ``gsx``/``gsy`` and counts
    ``gcn`` per polarity (ON at 0). Any other split of a cluster that small (a bean lying across the belt, its
    two arcs apart) is one object's."""
    main = -1
    for g in range(ng):
        if gn[g] >= min_part and (main < 0 or gn[g] > gn[main]):
            main = g
    n_main = gcn[main, 0] + gcn[main, 1]
    mx = (gsx[main, 0] + gsx[main, 1]) / n_main
    my = (gsy[main, 0] + gsy[main, 1]) / n_main
    for g in range(ng):
        if g == main or gn[g] < min_part:
            continue
        n = gcn[g, 0] + gcn[g, 1]
        if gcn[g, 0] < (1.0 - CHORD_BOTH_EDGES) * n:
            return False
        if ((gsx[g, 0] + gsx[g, 1]) / n - mx) * lead[0] + ((gsy[g, 0] + gsy[g, 1]) / n - my) * lead[1] >= 0.0:
            return False
    return True


@numba.njit(cache=True, nogil=True)
def split_clusters(ev, t_end, measured, object_px, min_part, pct, motion, sensor):
    """The :class:`~._layout.Measurements` ``measured`` with every oversized cluster split into its objects.

    A cluster whose extent (``2 * half``) exceeds ``object_px`` on either axis is
    split when at least two groups of components, each fitting one object and
    holding ``min_part`` events or more, are found; otherwise it stays as it is.
    Once the tracks' mean velocity ``motion`` is known (non-zero), so is a
    cluster longer than :data:`SPLIT_FROM` of ``object_px`` on either axis whose
    box comes that close to an edge of the ``sensor`` (width, height): an
    object entering the view behind a tracked one it touches is cut by the
    sensor's edge, the two together still fit ``object_px``, and its leading arc
    lies behind the other's trailing arc (:func:`_leads`); such a cluster is
    split only into one whole object and leading arcs behind it
    (:func:`_entering_behind`).
    Only events nearer to this cluster's centre than to any other count for it.
    ``ev`` are the packet's :class:`~._layout.EventColumns`, ``pct`` the
    extent percentile of :func:`~._density.extent_centres`.
    """
    x, y, t, p = ev
    cen, age, half = measured
    m = cen.shape[0]
    oc = np.empty((m * MAX_PARTS, 2))
    oa = np.empty(m * MAX_PARTS)
    oh = np.empty((m * MAX_PARTS, 2))
    k = 0
    C = SPLIT_CELL
    moving = motion[0] != 0.0 or motion[1] != 0.0
    # an ON arc may lie this far behind a group's OFF part and still be the same object's (its ends beside
    # the widest points across the motion fire little and break off)
    slack = SIDE_SLACK * 0.5 * object_px / C
    pol_sums = np.zeros((2, 3))
    for s in range(m):
        size = 2.0 * max(half[s, 0], half[s, 1])
        reach = SPLIT_FROM * object_px + BOX_PAD  # how near the sensor's edge a cluster cut by it lies
        at_edge = (
            min(cen[s, 0] - half[s, 0], cen[s, 1] - half[s, 1]) < reach
            or cen[s, 0] + half[s, 0] > sensor[0] - 1 - reach
            or cen[s, 1] + half[s, 1] > sensor[1] - 1 - reach
        )
        if size <= (SPLIT_FROM * object_px if moving and at_edge else object_px):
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
        # ON and OFF events on two images side by side (one empty column between): touching outlines
        # face each other with opposite polarities (see partition_touching)
        off_col = nx + 1
        img = np.zeros((ny, 2 * nx + 1), np.int64)
        for i in range(x.shape[0]):
            xi = np.int64(x[i])
            yi = np.int64(y[i])
            if x0 <= xi <= x1 and y0 <= yi <= y1 and _nearest(cen, float(xi), float(yi)) == s:
                img[(yi - y0) // C, (xi - x0) // C + (0 if p[i] > 0 else off_col)] += 1
        label = np.full(img.shape, -1, np.int64)
        nc = _components(img, label)
        count = np.zeros(nc, np.int64)
        bb = np.empty((nc, 4), np.int64)  # cell bounds x0, x1, y0, y1
        bb[:, 0] = nx
        bb[:, 1] = -1
        bb[:, 2] = ny
        bb[:, 3] = -1
        # per component: polarity (1 ON, 0 OFF) and coordinate sums; over the cluster, the ON events'
        # mean minus the OFF events' mean (the direction from an object's trailing to its leading edge)
        pol = np.zeros(nc, np.int64)
        sx = np.zeros(nc)
        sy = np.zeros(nc)
        lead = np.zeros(2)
        n_on = 0
        n_off = 0
        for cy in range(ny):
            for col in range(2 * nx + 1):
                c = label[cy, col]
                if c >= 0:
                    cx = col if col < nx else col - off_col
                    v = img[cy, col]
                    pol[c] = 1 if col < nx else 0
                    sx[c] += v * cx
                    sy[c] += v * cy
                    if col < nx:
                        lead[0] += v * cx
                        lead[1] += v * cy
                        n_on += v
                    else:
                        n_off += v
                    count[c] += v
                    bb[c, 0] = min(bb[c, 0], cx)
                    bb[c, 1] = max(bb[c, 1], cx)
                    bb[c, 2] = min(bb[c, 2], cy)
                    bb[c, 3] = max(bb[c, 3], cy)
        # the largest components first found the groups; each further one joins the group it still
        # fits one object with (the arcs of one outline) whose box grows least, else it founds its own
        mx_off = 0.0
        my_off = 0.0
        for c in range(nc):
            if pol[c] == 0:
                mx_off += sx[c]
                my_off += sy[c]
        pol_sums[0, 0] = lead[0]
        pol_sums[0, 1] = lead[1]
        pol_sums[0, 2] = n_on
        pol_sums[1, 0] = mx_off
        pol_sums[1, 1] = my_off
        pol_sums[1, 2] = n_off
        lead = _lead(pol_sums, motion)
        # per group: coordinate sums and counts of its ON (column 0) and OFF (column 1) events
        gsx = np.zeros((nc, 2))
        gsy = np.zeros((nc, 2))
        gcn = np.zeros((nc, 2))
        order = np.argsort(-count)
        group = np.full(nc, -1, np.int64)
        gb = np.empty((nc, 4), np.int64)
        gn = np.zeros(nc, np.int64)
        ng = 0
        lim = object_px / C
        # first the objects' two arcs: large ON and OFF components paired one to one, the pair that
        # fits one object in the smallest box first, the ON part leading
        big_on = 0
        for c in range(nc):
            if count[c] >= 0.5 * min_part and pol[c] == 1:
                big_on += 1
        npair = 0
        pa = np.empty(big_on * nc + 1, np.int64)
        pb = np.empty(big_on * nc + 1, np.int64)
        pcost = np.empty(big_on * nc + 1)
        for a in range(nc):
            if count[a] < 0.5 * min_part or pol[a] != 1:
                continue
            for b in range(nc):
                if count[b] < 0.5 * min_part or pol[b] != 0:
                    continue
                ux = max(bb[a, 1], bb[b, 1]) - min(bb[a, 0], bb[b, 0]) + 1
                uy = max(bb[a, 3], bb[b, 3]) - min(bb[a, 2], bb[b, 2]) + 1
                if ux > lim or uy > lim:
                    continue
                arc_x = np.array([sx[a], 0.0])
                arc_y = np.array([sy[a], 0.0])
                arc_n = np.array([float(count[a]), 0.0])
                if not _leads(arc_x, arc_y, arc_n, sx[b], sy[b], count[b], 0, lead, slack):
                    continue
                pa[npair] = a
                pb[npair] = b
                pcost[npair] = ux * uy
                npair += 1
        for q in np.argsort(pcost[:npair]):
            a = pa[q]
            b = pb[q]
            if group[a] >= 0 or group[b] >= 0:
                continue
            g = ng
            ng += 1
            group[a] = g
            group[b] = g
            gb[g, 0] = min(bb[a, 0], bb[b, 0])
            gb[g, 1] = max(bb[a, 1], bb[b, 1])
            gb[g, 2] = min(bb[a, 2], bb[b, 2])
            gb[g, 3] = max(bb[a, 3], bb[b, 3])
            gn[g] = count[a] + count[b]
            gsx[g, 0] = sx[a]
            gsy[g, 0] = sy[a]
            gcn[g, 0] = count[a]
            gsx[g, 1] = sx[b]
            gsy[g, 1] = sy[b]
            gcn[g, 1] = count[b]
        # then every other component, largest first
        for oi in range(nc):
            c = order[oi]
            if group[c] >= 0:
                continue
            best = -1
            grow = 0
            for g in range(ng):
                ux = max(gb[g, 1], bb[c, 1]) - min(gb[g, 0], bb[c, 0]) + 1
                uy = max(gb[g, 3], bb[c, 3]) - min(gb[g, 2], bb[c, 2]) + 1
                more = ux * uy - (gb[g, 1] - gb[g, 0] + 1) * (gb[g, 3] - gb[g, 2] + 1)
                if not _leads(gsx[g], gsy[g], gcn[g], sx[c], sy[c], count[c], pol[c], lead, slack):
                    continue
                if ux <= lim and uy <= lim and (best < 0 or more < grow):
                    best = g
                    grow = more
            if best >= 0:
                g = best
                group[c] = g
                gb[g, 0] = min(gb[g, 0], bb[c, 0])
                gb[g, 1] = max(gb[g, 1], bb[c, 1])
                gb[g, 2] = min(gb[g, 2], bb[c, 2])
                gb[g, 3] = max(gb[g, 3], bb[c, 3])
                gn[g] += count[c]
            if group[c] < 0 and ng < nc:
                g = ng
                group[c] = g
                gb[g] = bb[c]
                gn[g] = count[c]
                ng += 1
            j = 1 - pol[c]
            gsx[group[c], j] += sx[c]
            gsy[group[c], j] += sy[c]
            gcn[group[c], j] += count[c]
        big = 0
        for g in range(ng):
            if gn[g] >= min_part:
                big += 1
        if big < 2 or (size <= object_px and not _entering_behind(gsx, gsy, gcn, gn, ng, min_part, lead)):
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
                col = (xi - x0) // C + (0 if p[i] > 0 else off_col)
                c = label[(yi - y0) // C, col]
                if c >= 0 and img[(yi - y0) // C, col] > 0:
                    g = group[c]
                    if gn[g] >= min_part:
                        hx[g, xi - x0] += 1
                        hy[g, yi - y0] += 1
                        ha[g] += t_end - t[i]
        done = 0
        for g in range(ng):
            if gn[g] < min_part or done >= MAX_PARTS:
                continue
            oa[k] = _measure(hx[g], hy[g], ha[g], x0, y0, pct, oc[k], oh[k])
            k += 1
            done += 1
    return Measurements(oc[:k].copy(), oa[:k].copy(), oh[:k].copy())


#: Pixels by which two objects' boxes may be apart and still touch, and by which a component given
#: to an object may stick out of its box.
TOUCH_PAD = 4
#: A component goes whole to the object whose box holds most of its events, unless it sticks out of
#: that box and another box holds at least this share as many of its events (a component that runs
#: across a contact): then each of its events goes to the nearest object whose box holds it. With
#: outline votes (each event votes for one member only) a second member with :data:`MIN_OWN` votes
#: shares it too: two objects' arcs of one polarity joined at a contact (a bean's trailing arc and the
#: end of one lying across the belt beside it) made one component, and the smaller share was lost.
SHARED = 0.5
#: A measurement within this distance of a track's prediction is that track's object.
NEAR_PX = 15.0
#: Fewest events an object needs from its own components to be re-measured from them.
MIN_OWN = 20
#: Columns of a proposed merged measurement: centre x, y, half sides x, y, mean age.
UNION = 5


@numba.njit(cache=True, nogil=True)
def _find(parent, a):
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


@numba.njit(cache=True, nogil=True)
def _touching_groups(bc, bh, pad):
    """Root of each box's group: boxes (centres ``bc``, half sides ``bh``) within ``pad`` of each other chain."""
    m = bc.shape[0]
    parent = np.arange(m)
    for a in range(m):
        for b in range(a + 1, m):
            if abs(bc[a, 0] - bc[b, 0]) <= bh[a, 0] + bh[b, 0] + pad and abs(bc[a, 1] - bc[b, 1]) <= (
                bh[a, 1] + bh[b, 1] + pad
            ):
                ra = _find(parent, a)
                rb = _find(parent, b)
                if ra != rb:
                    parent[max(ra, rb)] = min(ra, rb)
    for a in range(m):
        parent[a] = _find(parent, a)
    return parent


@numba.njit(cache=True, nogil=True)
def _object_boxes(meas, halves, preds, pred_half, near_px):
    """Each measurement's box: the track's prediction and last extent when a track predicted it within ``near_px``.

    A measurement of an object beside a neighbour is pulled toward it; the
    track's prediction and its extent from the packets before are not.
    Returns ``(centres, half sides, track)``: per measurement the slot of the
    track whose box it took (-1: none).
    """
    m = meas.shape[0]
    bc = meas.copy()
    bh = halves.copy()
    track = np.full(m, -1, np.int64)
    lim = near_px * near_px
    for s in range(m):
        best = -1
        bd = lim
        for j in range(preds.shape[0]):
            if not (preds[j, 0] == preds[j, 0]) or pred_half[j, 0] <= 0.0:
                continue
            d2 = (preds[j, 0] - meas[s, 0]) ** 2 + (preds[j, 1] - meas[s, 1]) ** 2
            if d2 < bd:
                bd = d2
                best = j
        if best >= 0:
            bc[s, 0] = preds[best, 0]
            bc[s, 1] = preds[best, 1]
            bh[s, 0] = pred_half[best, 0]
            bh[s, 1] = pred_half[best, 1]
            track[s] = best
    return bc, bh, track


#: Weight of one packet's outline in a track's running outline (the rest is the packets' before).
OUTLINE_WEIGHT = 0.15


@numba.njit(cache=True, nogil=True)
def _outline_gap(shape, cx, cy, px, py):
    """Distance of ``(px, py)`` from the outline ellipse ``{v: vᵀ S⁻¹ v = 1}`` centred on ``(cx, cy)``, measured
    along the ray from the centre (``shape`` = xx, xy, yy of ``S``); ``inf`` when ``S`` is not positive definite."""
    det = shape[0] * shape[2] - shape[1] * shape[1]
    if det <= 0.0 or shape[0] <= 0.0:
        return math.inf
    vx = px - cx
    vy = py - cy
    m2 = (shape[2] * vx * vx - 2.0 * shape[1] * vx * vy + shape[0] * vy * vy) / det
    if m2 <= 0.0:
        return math.sqrt(min(shape[0], shape[2]))
    r = math.hypot(vx, vy)
    return abs(r - r / math.sqrt(m2))  # r / sqrt(m2): the outline's radius in the event's direction


@numba.njit(cache=True, nogil=True)
def _nearest_outline(shapes, boxes, members, px, py):
    """Index into ``members`` of the object, among those whose box (``boxes``: centres, half sides;
    :data:`TOUCH_PAD` more on each side) holds ``(px, py)``, whose outline ellipse (``shapes`` rows, centred on
    the box) lies nearest to it; -1 when no box holds it. Boxes say where an object may be (its largest extent
    around its prediction), outlines which of several overlapping boxes' objects an event belongs to."""
    bc, bh = boxes
    best = -1
    bd = math.inf
    for q in range(members.shape[0]):
        s = members[q]
        if abs(px - bc[s, 0]) > bh[s, 0] + TOUCH_PAD or abs(py - bc[s, 1]) > bh[s, 1] + TOUCH_PAD:
            continue
        if best < 0:  # the gap is only needed once a second box holds the event (most events lie in one)
            best = q
            continue
        if bd == math.inf:
            bd = _outline_gap(shapes[members[best]], bc[members[best], 0], bc[members[best], 1], px, py)
        g = _outline_gap(shapes[s], bc[s, 0], bc[s, 1], px, py)
        if g < bd:
            bd = g
            best = q
    return best


@numba.njit(cache=True, nogil=True)
def _outline_of(moments, centre):
    """The outline ellipse (xx, xy, yy) of events with raw moments ``moments`` (n, Σx, Σy, Σxx, Σxy, Σyy) about
    ``centre``: twice their second moments about it (the rim of an ellipse of semi-axes a, b has second moments
    a²/2, b²/2 along them)."""
    out = np.zeros(3)
    n = moments[0]
    if n <= 0.0:
        return out
    mx = moments[1] / n
    my = moments[2] / n
    cx = centre[0]
    cy = centre[1]
    out[0] = 2.0 * (moments[3] / n - 2.0 * cx * mx + cx * cx)
    out[1] = 2.0 * (moments[4] / n - cx * my - cy * mx + cx * cy)
    out[2] = 2.0 * (moments[5] / n - 2.0 * cy * my + cy * cy)
    return out


@numba.njit(cache=True, nogil=True)
def _keep_outline(track_shape, k, shape, box_half):
    """Blend one packet's outline ``shape`` into the running outline of track slot ``k`` (in place), shrunk where
    it would reach beyond the ellipse through the corners of the track's box (half sides ``box_half``): a
    neighbour's arc taken in one packet must not widen the outline that takes the next packet's arcs."""
    if shape[0] <= 0.0 or shape[2] <= 0.0 or shape[0] * shape[2] <= shape[1] * shape[1]:
        return
    w = OUTLINE_WEIGHT if track_shape[k, 0] > 0.0 else 1.0
    for a in range(3):
        track_shape[k, a] = (1.0 - w) * track_shape[k, a] + w * shape[a]
    for a in range(2):
        cap = 2.0 * box_half[a] * box_half[a]
        if cap > 0.0 and track_shape[k, 2 * a] > cap:
            scale = cap / track_shape[k, 2 * a]
            for b in range(3):
                track_shape[k, b] *= scale


@numba.njit(cache=True, nogil=True)
def _outlines(bc, bh, track, track_shape, outline):
    """Each measurement's outline ellipse (rows xx, xy, yy): its track's running outline when it has one (and
    ``outline``), else the ellipse through the corners of its box (``bc`` ± ``bh``)."""
    m = bc.shape[0]
    out = np.zeros((m, 3))
    for s in range(m):
        k = track[s]
        if outline and k >= 0 and track_shape[k, 0] > 0.0:
            out[s] = track_shape[k]
        else:
            out[s, 0] = 2.0 * bh[s, 0] * bh[s, 0]
            out[s, 2] = 2.0 * bh[s, 1] * bh[s, 1]
    return out


@numba.njit(cache=True, nogil=True)
def _learn_lone_outlines(ev, meas, boxes, track, track_shape, grouped):
    """Update the running outline of every tracked measurement that touches no neighbour (``grouped`` false)
    from the events in its box (``boxes``: centres, half sides; :data:`TOUCH_PAD` more on each side), so that
    it is known when a neighbour comes close."""
    x, y, _, p = ev
    bc, bh = boxes
    m = meas.shape[0]
    lone = np.empty(m, np.int64)
    n_lone = 0
    for s in range(m):
        if not grouped[s] and track[s] >= 0:
            lone[n_lone] = s
            n_lone += 1
    if n_lone == 0:
        return
    mom = np.zeros((m, 6))
    n_on = np.zeros(m)
    for i in range(x.shape[0]):
        xi = float(x[i])
        yi = float(y[i])
        for j in range(n_lone):
            s = lone[j]
            if abs(xi - bc[s, 0]) <= bh[s, 0] + TOUCH_PAD and abs(yi - bc[s, 1]) <= bh[s, 1] + TOUCH_PAD:
                _add_moments(mom[s], xi, yi)
                n_on[s] += 1.0 if p[i] > 0 else 0.0
                break
    for s in range(m):
        tot = mom[s, 0]
        if tot >= MIN_OWN and CHORD_BOTH_EDGES * tot <= n_on[s] <= (1.0 - CHORD_BOTH_EDGES) * tot:
            _keep_outline(track_shape, track[s], _outline_of(mom[s], meas[s]), bh[s])


@numba.njit(cache=True, nogil=True)
def _add_moments(mom, xi, yi):
    """Add one event to raw moments (n, Σx, Σy, Σxx, Σxy, Σyy), in place."""
    mom[0] += 1.0
    mom[1] += xi
    mom[2] += yi
    mom[3] += xi * xi
    mom[4] += xi * yi
    mom[5] += yi * yi


@numba.njit(cache=True, nogil=True)
def partition_touching(ev, t_end, measured, tracks, pct, object_px, motion, chord_axis, outline):
    """Re-measure, in place, every object whose box touches a neighbour's from its own outline components.

    Objects of one kind on one background moving together make events of one
    polarity on their leading edge and of the other on their trailing edge.
    Where two such outlines touch, the edge of one faces the other's opposite
    edge, so their events there differ in polarity: the 8-connected components
    of the ON and of the OFF events, taken apart, do not run across the
    contact. Each component goes whole to the object whose box (the track's
    prediction and largest extent, :func:`_object_boxes`) holds most of its
    events, among the objects it lies on the right side of
    (:func:`_keep_sides`) — with ``outline``, whose outline ellipse lies nearest
    to most of its events instead (:func:`_nearest_outline`: the ellipse each
    track learnt from the events it owned in the packets before, moved to its
    prediction; a track without one, or a measurement without a track, has the
    ellipse through its box's corners), so that objects whose boxes overlap
    keep their own arcs; each object's centre and half sides are then the
    midpoint and half sides of the robust extent (percentile ``pct``) of its own components'
    events — or, with ``chord_axis`` 0 or 1, their silhouette's centroid from its chords
    (:func:`~._density.chord_centre`) — and its age their mean age before ``t_end``. ``measured`` are the
    :class:`~._layout.Measurements` of the packet's events ``ev``
    (:class:`~._layout.EventColumns`); ``tracks`` is ``(preds, pred_half,
    track_shape)``: the tracks' predictions (NaN rows: dead slots), largest
    extents so far and running outlines (rows xx, xy, yy; 0: none), the last
    updated in place with ``outline`` (:func:`_outline_of` of each tracked
    object's own events, also of objects without a neighbour).

    Members that look like one object's two halves are proposed for a merge
    (:func:`_merge_halves`; ``object_px`` > 0; ``motion`` is the tracks' mean
    velocity, zero when unknown). Returns ``(merged, union)``:
    per measurement, the measurement it would be merged into (-1: none) and
    the merged measurement (:data:`UNION` columns); the measurements
    themselves keep their own values (the tracks decide,
    :func:`~._table._resolve_merged`).
    """
    x, y, t, p = ev
    meas, ages, halves = measured
    preds, pred_half, track_shape = tracks
    m = meas.shape[0]
    merged = np.full(m, -1, np.int64)
    union = np.zeros((m, UNION))
    if m == 0:
        return merged, union
    bc, bh, track = _object_boxes(meas, halves, preds, pred_half, NEAR_PX)
    root = _touching_groups(bc, bh, 2.0 * TOUCH_PAD)
    grouped = np.zeros(m, np.bool_)
    for s in range(m):
        if root[s] != s:
            grouped[s] = True
            grouped[root[s]] = True
    if outline:
        _learn_lone_outlines(ev, meas, (bc, bh), track, track_shape, grouped)
    if m < 2:
        return merged, union
    shapes = _outlines(bc, bh, track, track_shape, outline)
    members = np.empty(m, np.int64)
    for r in range(m):
        nm = 0
        for s in range(m):
            if root[s] == r:
                members[nm] = s
                nm += 1
        if nm < 2:
            continue
        x0 = 1 << 30
        y0 = 1 << 30
        x1 = -(1 << 30)
        y1 = -(1 << 30)
        for q in range(nm):
            s = members[q]
            x0 = min(x0, int(math.floor(bc[s, 0] - bh[s, 0])) - 2 * TOUCH_PAD)
            x1 = max(x1, int(math.ceil(bc[s, 0] + bh[s, 0])) + 2 * TOUCH_PAD)
            y0 = min(y0, int(math.floor(bc[s, 1] - bh[s, 1])) - 2 * TOUCH_PAD)
            y1 = max(y1, int(math.ceil(bc[s, 1] + bh[s, 1])) + 2 * TOUCH_PAD)
        x0 = max(x0, 0)
        y0 = max(y0, 0)
        if x1 < x0 or y1 < y0:
            continue
        nx = x1 - x0 + 1
        ny = y1 - y0 + 1
        # one image per polarity, side by side: ON at columns [0, nx), OFF at [nx + 1, 2 nx + 1) (one
        # empty column between, so that no component runs from one into the other)
        img = np.zeros((ny, 2 * nx + 1), np.int64)
        for i in range(x.shape[0]):
            xi = np.int64(x[i])
            yi = np.int64(y[i])
            if x0 <= xi <= x1 and y0 <= yi <= y1:
                img[yi - y0, xi - x0 + (0 if p[i] > 0 else nx + 1)] += 1
        label = np.full(img.shape, -1, np.int64)
        nc = _components(img, label)
        # votes: events of each component inside each member's box (TOUCH_PAD more on each side)
        votes = np.zeros((nc, nm), np.int64)
        total = np.zeros(nc, np.int64)
        # per component its coordinate sums and polarity (1 ON); over the group the ON and OFF
        # events' coordinate sums (row 0 ON, row 1 OFF: x, y, count)
        comp_sums = np.zeros((nc, 2))
        comp_on = np.zeros(nc, np.int64)
        pol_sums = np.zeros((2, 3))
        for i in range(x.shape[0]):
            xi = np.int64(x[i])
            yi = np.int64(y[i])
            if not (x0 <= xi <= x1 and y0 <= yi <= y1):
                continue
            c = label[yi - y0, xi - x0 + (0 if p[i] > 0 else nx + 1)]
            total[c] += 1
            comp_sums[c, 0] += xi
            comp_sums[c, 1] += yi
            j = 0 if p[i] > 0 else 1
            comp_on[c] = 1 - j
            pol_sums[j, 0] += xi
            pol_sums[j, 1] += yi
            pol_sums[j, 2] += 1.0
            if outline:
                q = _nearest_outline(shapes, (bc, bh), members[:nm], float(xi), float(yi))
                if q >= 0:
                    votes[c, q] += 1
                continue
            for q in range(nm):
                s = members[q]
                if abs(xi - bc[s, 0]) <= bh[s, 0] + TOUCH_PAD and abs(yi - bc[s, 1]) <= bh[s, 1] + TOUCH_PAD:
                    votes[c, q] += 1
        lead = _lead(pol_sums, motion)
        _keep_sides(votes, total, comp_sums, comp_on, lead, members[:nm], (bc, bh))
        owner = np.full(nc, -1, np.int64)  # member index, -1: no box holds it, -2: shared (per event)
        for c in range(nc):
            best = 0
            for q in range(nm):
                if votes[c, q] > votes[c, best]:
                    best = q
            if votes[c, best] == 0:
                continue
            owner[c] = best
            if votes[c, best] < total[c]:
                for q in range(nm):
                    if q != best and (votes[c, q] >= SHARED * votes[c, best] or (outline and votes[c, q] >= MIN_OWN)):
                        owner[c] = -2
        hx = np.zeros((nm, nx), np.int64)
        hy = np.zeros((nm, ny), np.int64)
        ha = np.zeros(nm)
        n_on = np.zeros(nm, np.int64)
        mom = np.zeros((nm, 6))  # each member's own events' raw moments (for its outline)
        # each member's first and last event along the motion per line across it (see chord_centre)
        lines = (ny if chord_axis == 0 else nx) if chord_axis >= 0 else 0
        cmin = np.full((nm, lines), np.iinfo(np.int64).max, np.int64)
        cmax = np.full((nm, lines), np.iinfo(np.int64).min, np.int64)
        for i in range(x.shape[0]):
            xi = np.int64(x[i])
            yi = np.int64(y[i])
            if not (x0 <= xi <= x1 and y0 <= yi <= y1):
                continue
            c = label[yi - y0, xi - x0 + (0 if p[i] > 0 else nx + 1)]
            q = owner[c]
            if q == -2 and outline:
                q = _nearest_outline(shapes, (bc, bh), members[:nm], float(xi), float(yi))
            elif q == -2:  # the nearest member whose box holds the event
                bd = math.inf
                for j in range(nm):
                    s = members[j]
                    dx = xi - bc[s, 0]
                    dy = yi - bc[s, 1]
                    if abs(dx) <= bh[s, 0] + TOUCH_PAD and abs(dy) <= bh[s, 1] + TOUCH_PAD and dx * dx + dy * dy < bd:
                        bd = dx * dx + dy * dy
                        q = j
            if q < 0:
                continue
            hx[q, xi - x0] += 1
            hy[q, yi - y0] += 1
            ha[q] += t_end - t[i]
            n_on[q] += 1 if p[i] > 0 else 0
            _add_moments(mom[q], float(xi), float(yi))
            if chord_axis == 0:
                cmin[q, yi - y0] = min(cmin[q, yi - y0], xi)
                cmax[q, yi - y0] = max(cmax[q, yi - y0], xi)
            elif chord_axis == 1:
                cmin[q, xi - x0] = min(cmin[q, xi - x0], yi)
                cmax[q, xi - x0] = max(cmax[q, xi - x0], yi)
        for q in range(nm):
            tot = hx[q].sum()
            if tot < MIN_OWN:
                continue
            s = members[q]
            ages[s] = _measure(hx[q], hy[q], ha[q], x0, y0, pct, meas[s], halves[s])
            # an outline needs both edges (one arc alone gives a thin ellipse beside the object's centre)
            if outline and track[s] >= 0 and CHORD_BOTH_EDGES * tot <= n_on[q] <= (1.0 - CHORD_BOTH_EDGES) * tot:
                _keep_outline(track_shape, track[s], _outline_of(mom[q], meas[s]), bh[s])
        if object_px > 0.0 and (lead[0] != 0.0 or lead[1] != 0.0):
            _merge_halves(
                members[:nm], (hx, hy, ha, n_on), (lead[0], lead[1]), (x0, y0, pct, object_px), measured, merged, union
            )
        if chord_axis >= 0:
            # after the halves are matched: they compare the members' extents, not their silhouettes
            for q in range(nm):
                tot = hx[q].sum()
                # chords need both edges: a member that owns only one arc keeps its extent's midpoint
                if tot < MIN_OWN or not (CHORD_BOTH_EDGES * tot <= n_on[q] <= (1.0 - CHORD_BOTH_EDGES) * tot):
                    continue
                c = meas[members[q]]
                h = halves[members[q]]
                if chord_axis == 0:
                    lo, across = y0, _robust_bounds(hy[q], y0, tot, 0.0)
                else:
                    lo, across = x0, _robust_bounds(hx[q], x0, tot, 0.0)
                extent = (c[0] - h[0], c[0] + h[0], c[1] - h[1], c[1] + h[1])
                chord_centre(cmin[q], cmax[q], lo, extent, across, c, h, chord_axis)
    return merged, union


@numba.njit(cache=True, nogil=True)
def _lead(pol_sums, motion):
    """Unit direction from a group's trailing to its leading edges: along the tracks' ``motion`` when known (the ON
    minus OFF mean of a few arcs points anywhere), toward the side the ON events lead on (``pol_sums``: rows ON,
    OFF of x sum, y sum, count); zero when either polarity is missing."""
    out = np.zeros(2)
    if pol_sums[0, 2] == 0.0 or pol_sums[1, 2] == 0.0:
        return out
    out[0] = pol_sums[0, 0] / pol_sums[0, 2] - pol_sums[1, 0] / pol_sums[1, 2]
    out[1] = pol_sums[0, 1] / pol_sums[0, 2] - pol_sums[1, 1] / pol_sums[1, 2]
    along = out[0] * motion[0] + out[1] * motion[1]
    if along != 0.0:
        out[0] = motion[0] if along > 0.0 else -motion[0]
        out[1] = motion[1] if along > 0.0 else -motion[1]
    norm = math.hypot(out[0], out[1])
    if norm > 0.0:
        out /= norm
    return out


#: A leading-edge (ON) component may go to an object only if its centre lies no further behind the
#: object's box centre than this share of the box's half side along the motion (a trailing one
#: likewise ahead): one object's leading arc is ahead of its centre, its trailing arc behind.
SIDE_SLACK = 0.25


@numba.njit(cache=True, nogil=True)
def _keep_sides(votes, total, comp_sums, comp_on, lead, members, boxes):
    """Withdraw each component's votes for the objects it lies on the wrong side of, in place.

    Where a bean's trailing (OFF) arc touches the leading (ON) arc of the bean
    behind it, the box of the one in front also holds the other's leading arc:
    an ON component that lies behind a box's centre along the motion ``lead``
    (by more than :data:`SIDE_SLACK` of its half side) is another object's
    leading edge, and an OFF component ahead of it another's trailing edge.
    ``boxes`` are the members' box centres and half sides; no-op without a lead.
    """
    bc, bh = boxes
    if lead[0] == 0.0 and lead[1] == 0.0:
        return
    for c in range(votes.shape[0]):
        if total[c] == 0:
            continue
        mx = comp_sums[c, 0] / total[c]
        my = comp_sums[c, 1] / total[c]
        sign = 1.0 if comp_on[c] == 1 else -1.0
        for q in range(members.shape[0]):
            if votes[c, q] == 0:
                continue
            s = members[q]
            ahead = (mx - bc[s, 0]) * lead[0] + (my - bc[s, 1]) * lead[1]
            reach = abs(lead[0]) * bh[s, 0] + abs(lead[1]) * bh[s, 1]
            if sign * ahead < -SIDE_SLACK * reach:
                votes[c, q] = 0


#: A member's centre is its silhouette's centroid (``chord_axis`` >= 0) only when at least this share of its
#: events is ON and at least this share OFF: its leading and trailing edges both bound its chords.
CHORD_BOTH_EDGES = 0.25

#: Two members are one object's front and back halves only when the one ahead holds at least this
#: larger share of ON events than the one behind (a leading ON arc and a trailing OFF arc).
HALVES_POLARITY = 0.4
#: ... and when the line between their centres is at most this steep against the motion.
HALVES_ACROSS = 0.5


@numba.njit(cache=True, nogil=True)
def _boxes_fit(centre, half, a, b, size):
    """Whether the intervals ``centre ± half`` of entries ``a`` and ``b`` together span at most ``size``."""
    return max(centre[a] + half[a], centre[b] + half[b]) - min(centre[a] - half[a], centre[b] - half[b]) <= size


@numba.njit(cache=True, nogil=True)
def _merge_halves(members, own, lead, box, measured, merged, union):
    """Propose merging the members of one touching group that look like the two halves of one object.

    A track born on the visible part of an entering object, or on one arc of
    an object beside a neighbour, may come to own only that object's leading
    (ON) arc while a second track owns its trailing (OFF) arc; each keeps its
    arc from then on. Two members are merged when their measured boxes together
    and the robust extent of their events together still fit ``object_px`` on
    both axes, the line between
    their centres runs along the motion (``lead``: the direction of motion,
    pointing to the side the ON events lead on; at most
    :data:`HALVES_ACROSS` across it), and
    the one ahead holds the larger share of ON events by at least
    :data:`HALVES_POLARITY`. ``merged`` then names for the second member the
    first, and ``union`` holds, in the second's row, the centre, half sides and
    age of their events together. A member takes part in one merge at most.
    ``own`` are the members' own event histograms ``hx``/``hy`` (from
    ``box[0]``, ``box[1]``), summed ages ``ha`` and ON counts ``n_on``;
    ``box`` is ``(x0, y0, pct, object_px)``.
    """
    hx, hy, ha, n_on = own
    meas, ages, halves = measured
    x0, y0, pct, object_px = box
    lx, ly = lead
    nm = members.shape[0]
    tots = np.zeros(nm)
    for q in range(nm):
        tots[q] = hx[q].sum()
    taken = np.zeros(nm, np.bool_)
    cen = np.empty(2)
    half = np.empty(2)
    for a in range(nm):
        if tots[a] < MIN_OWN or taken[a]:
            continue
        for b in range(a + 1, nm):
            sa = members[a]
            sb = members[b]
            if tots[b] < MIN_OWN or taken[b] or taken[a]:
                continue
            dx = meas[sa, 0] - meas[sb, 0]
            dy = meas[sa, 1] - meas[sb, 1]
            along = dx * lx + dy * ly
            across = abs(dx * ly - dy * lx)
            if across > HALVES_ACROSS * abs(along):
                continue
            front_on = n_on[a] / tots[a]
            back_on = n_on[b] / tots[b]
            if along < 0.0:
                front_on, back_on = back_on, front_on
            if front_on - back_on < HALVES_POLARITY:
                continue
            # the two measured boxes together must fit one object (the union's robust extent alone
            # would drop a member cut off from the other by a gap)
            if not (
                _boxes_fit(meas[:, 0], halves[:, 0], sa, sb, object_px)
                and _boxes_fit(meas[:, 1], halves[:, 1], sa, sb, object_px)
            ):
                continue
            age = _measure(hx[a] + hx[b], hy[a] + hy[b], ha[a] + ha[b], x0, y0, pct, cen, half)
            if 2.0 * half[0] > object_px or 2.0 * half[1] > object_px:
                continue
            union[sb, 0] = cen[0]
            union[sb, 1] = cen[1]
            union[sb, 2] = half[0]
            union[sb, 3] = half[1]
            union[sb, 4] = age
            merged[sb] = sa
            taken[a] = True
            taken[b] = True
