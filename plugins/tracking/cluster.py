"""jAER's cluster tracker (RectangularClusterTracker, seed 004 §15.4.4) as a second tracker stage.

Every event moves the best-supported cluster whose radius holds it (jAER: the
first found) — the cluster first
translated by its velocity to the event's time (inertia), then pushed toward the
event by the mixing factor; the velocity is low-pass filtered. An event no
cluster claims spawns one. At a fixed interval, clusters whose support decayed
are pruned, overlapping ones merged, and the positions of clusters with enough
support are logged; those logs become the track, smoothed by the same Kalman
filter as the mean-shift tracker, and the ROI sample is built the same way.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from pydantic import Field

from evsort.inspection.layout import Layout
from evsort.inspection.objects import ObjectSample
from evsort.inspection.packets import Packet
from evsort.inspection.stages import StageConfig, StreamContext, TrackerStage

from .kalman import CentreFilter
from .samples import ObjectBuilder, hand_out_events

#: Cluster state: centre, velocity (px/µs), time of the last update, support (decaying mass), birth time,
#: events taken, uid, alive flag, and the centre at the last interval (its pull corrects the velocity).
CLUSTER = Layout("cluster state", ("x", "y", "vx", "vy", "last_t", "mass", "birth", "nev", "uid", "alive", "px", "py"))
X, Y, VX, VY, LAST_T, MASS, BIRTH, NEV, UID, ALIVE, PX, PY = CLUSTER.offsets()
CLUSTER.verify(globals())
NCOL = CLUSTER.size

#: Settings vector of :func:`_run`, packed from the configuration: the radius that holds a cluster's
#: events (px), the mixing factor, the velocity and support time constants (µs), the support below
#: which a cluster is pruned and above which it is logged, and the update interval (µs).
SETTINGS = Layout(
    "cluster tracker settings", ("radius", "mixing", "vtau", "mtau", "min_mass", "visible_mass", "interval")
)
S_RADIUS, S_MIXING, S_VTAU, S_MTAU, S_MIN_MASS, S_VISIBLE_MASS, S_INTERVAL = SETTINGS.offsets()
SETTINGS.verify(globals(), "S_")

#: The clock :func:`_run` advances in place: the next cluster uid and the time of the next update (µs).
CLOCK = Layout("cluster tracker clock", ("next_uid", "next_update"))
C_NEXT_UID, C_NEXT_UPDATE = CLOCK.offsets()
CLOCK.verify(globals(), "C_")


class ClusterConfig(StageConfig):
    roi_size: int = Field(
        60, ge=4, le=1024, description="Side of the square ROI of each emitted object", json_schema_extra={"unit": "px"}
    )
    radius_px: float = Field(
        25.0,
        gt=1,
        le=500,
        description="An event within this distance of a cluster's centre belongs to it",
        json_schema_extra={"unit": "px"},
    )
    mixing: float = Field(0.01, gt=0, le=1, description="How far one event pushes its cluster toward itself")
    velocity_tau_us: float = Field(
        5000.0, gt=0, description="Time constant of the velocity low-pass (inertia)", json_schema_extra={"unit": "us"}
    )
    mass_tau_us: float = Field(
        10000.0, gt=0, description="Decay time of a cluster's support", json_schema_extra={"unit": "us"}
    )
    min_mass: float = Field(
        20.0, ge=0, description="Support below which a cluster is pruned", json_schema_extra={"unit": "events"}
    )
    visible_mass: float = Field(
        100.0, ge=0, description="Support a cluster needs to count as an object", json_schema_extra={"unit": "events"}
    )
    update_interval_us: int = Field(
        500,
        ge=10,
        le=1_000_000,
        description="Interval of pruning, merging and track logging",
        json_schema_extra={"unit": "us"},
    )
    max_clusters: int = Field(16, ge=1, le=256, description="Clusters alive at once")
    min_lifetime_us: int = Field(
        2000, ge=0, description="Shorter objects are dropped as noise", json_schema_extra={"unit": "us"}
    )
    margin_px: float = Field(
        8.0,
        ge=0,
        le=200,
        description="Extra border around the ROI while an object lives",
        json_schema_extra={"unit": "px"},
    )


@numba.njit(cache=True, nogil=True)
def _run(x, y, t, c, clock, S, log):
    """Advance the clusters ``c`` (max, NCOL) over a packet; write (t, uid, x, y, vx, vy) rows to ``log``.

    ``S`` is the :data:`SETTINGS` vector; ``clock`` (:data:`CLOCK`) is advanced in
    place. Returns the number of rows written.
    """
    radius = S[S_RADIUS]
    mixing = S[S_MIXING]
    vtau = S[S_VTAU]
    mtau = S[S_MTAU]
    min_mass = S[S_MIN_MASS]
    visible_mass = S[S_VISIBLE_MASS]
    interval = S[S_INTERVAL]
    next_uid = clock[C_NEXT_UID]
    next_update = clock[C_NEXT_UPDATE]
    r2 = radius * radius
    nl = 0
    m = c.shape[0]
    for i in range(x.shape[0]):
        ti = float(t[i])
        while ti >= next_update:
            # periodic update: prune, merge, log
            for k in range(m):
                if c[k, ALIVE] == 0:
                    continue
                c[k, MASS] *= math.exp(-(next_update - c[k, LAST_T]) / mtau) if next_update > c[k, LAST_T] else 1.0
                c[k, LAST_T] = max(c[k, LAST_T], next_update)
                if c[k, MASS] < min_mass:
                    c[k, ALIVE] = 0
            for a in range(m):
                if c[a, ALIVE] == 0:
                    continue
                for b in range(a + 1, m):
                    if c[b, ALIVE] == 0:
                        continue
                    if (c[a, X] - c[b, X]) ** 2 + (c[a, Y] - c[b, Y]) ** 2 < r2:
                        # the better-supported cluster absorbs the other and keeps its identity
                        keep, drop = (a, b) if c[a, MASS] >= c[b, MASS] else (b, a)
                        wa = c[keep, MASS]
                        wb = c[drop, MASS]
                        c[keep, X] = (wa * c[keep, X] + wb * c[drop, X]) / (wa + wb)
                        c[keep, Y] = (wa * c[keep, Y] + wb * c[drop, Y]) / (wa + wb)
                        c[keep, MASS] = wa + wb
                        c[drop, ALIVE] = 0
            for k in range(m):
                if c[k, ALIVE] == 0:
                    continue
                # the pull the events exerted over the interval corrects the velocity (inertia: a fraction per interval)
                a = min(1.0, interval / vtau)
                c[k, VX] += a * (c[k, X] - c[k, PX]) / interval
                c[k, VY] += a * (c[k, Y] - c[k, PY]) / interval
                c[k, PX] = c[k, X]
                c[k, PY] = c[k, Y]
            for k in range(m):
                if c[k, ALIVE] != 0 and c[k, MASS] >= visible_mass and nl < log.shape[0]:
                    log[nl, 0] = next_update
                    log[nl, 1] = c[k, UID]
                    log[nl, 2] = c[k, X]
                    log[nl, 3] = c[k, Y]
                    log[nl, 4] = c[k, VX]
                    log[nl, 5] = c[k, VY]
                    nl += 1
            next_update += interval
        xi = x[i]
        yi = y[i]
        # of the clusters whose radius holds the event, the best-supported one takes it: a young
        # noise cluster inside an object must not steal the object's events
        best = -1
        bm = -1.0
        for k in range(m):
            if c[k, ALIVE] == 0:
                continue
            dt = ti - c[k, LAST_T]
            px = c[k, X] + c[k, VX] * dt
            py = c[k, Y] + c[k, VY] * dt
            if (px - xi) ** 2 + (py - yi) ** 2 < r2 and c[k, MASS] > bm:
                bm = c[k, MASS]
                best = k
        if best >= 0:
            k = best
            dt = ti - c[k, LAST_T]
            px = c[k, X] + c[k, VX] * dt
            py = c[k, Y] + c[k, VY] * dt
            # PX/PY ride along with the inertial translation so the interval displacement measures the events' pull
            c[k, PX] += px - c[k, X]
            c[k, PY] += py - c[k, Y]
            c[k, X] = (1.0 - mixing) * px + mixing * xi
            c[k, Y] = (1.0 - mixing) * py + mixing * yi
            c[k, MASS] = c[k, MASS] * math.exp(-max(dt, 0.0) / mtau) + 1.0
            c[k, LAST_T] = ti
            c[k, NEV] += 1
        else:
            for k in range(m):
                if c[k, ALIVE] == 0:
                    c[k, X] = xi
                    c[k, Y] = yi
                    c[k, VX] = 0.0
                    c[k, VY] = 0.0
                    c[k, LAST_T] = ti
                    c[k, MASS] = 1.0
                    c[k, BIRTH] = ti
                    c[k, NEV] = 1
                    c[k, UID] = next_uid
                    c[k, ALIVE] = 1
                    c[k, PX] = xi
                    c[k, PY] = yi
                    next_uid += 1
                    break
    clock[C_NEXT_UID] = next_uid
    clock[C_NEXT_UPDATE] = next_update
    return nl


class ClusterTracker(TrackerStage):
    """jAER-style cluster tracker: nearest cluster, mixing factor, velocity inertia, pruning and merging."""

    name = "cluster_tracker"
    summary = "jAER's cluster tracker (nearest cluster, mixing factor, velocity inertia, pruning, merging)"
    Config = ClusterConfig

    def __init__(self, config=None, **overrides):
        super().__init__(config, **overrides)
        self.reset()

    def reset(self) -> None:
        self._c = np.zeros((self.config.max_clusters, NCOL))
        self._clock = CLOCK.pack(next_uid=1, next_update=0.0)
        self._started = False  # the first update is due one interval after the first packet's start
        self._S = self._settings()
        self._live: dict[int, ObjectBuilder] = {}
        self._next_id = 1

    def on_config_changed(self) -> None:
        if self._c.shape[0] != self.config.max_clusters:
            self.reset()
        self._S = self._settings()

    def setup(self, context: StreamContext) -> None:
        super().setup(context)
        self.reset()

    def process(self, packet: Packet) -> list[ObjectSample]:
        if self.context is None:
            self.setup(StreamContext(packet.events.width, packet.events.height))
        cfg = self.config
        ev = packet.events
        if not self._started:
            self._clock[C_NEXT_UPDATE] = float(packet.t_start + cfg.update_interval_us)
            self._started = True
        n_upd = int((packet.t_end - self._clock[C_NEXT_UPDATE]) // cfg.update_interval_us) + 2
        log = np.zeros((max(1, n_upd) * cfg.max_clusters, 6))
        # a trailing dummy time flushes the updates due inside this packet
        t = np.append(ev.t, packet.t_end - 1) if len(ev) == 0 or ev.t[-1] < packet.t_end - 1 else ev.t
        x = ev.x if len(t) == len(ev) else np.append(ev.x, np.uint16(0))
        y = ev.y if len(t) == len(ev) else np.append(ev.y, np.uint16(0))
        if len(t) != len(ev):
            # the flush event must not touch clusters: put it far outside every radius
            x = x.astype(np.float64)
            y = y.astype(np.float64)
            x[-1] = -1e9
            y[-1] = -1e9
        nl = _run(
            np.ascontiguousarray(x, np.float64),
            np.ascontiguousarray(y, np.float64),
            t,
            self._c,
            self._clock,
            self._S,
            log,
        )
        if len(t) != len(ev):
            # the dummy spawned a cluster far away: remove it
            far = self._c[:, X] < -1e8
            self._c[far, ALIVE] = 0
        moves = {}
        for row in log[:nl]:
            tt, uid, cx, cy = row[0], int(row[1]), row[2], row[3]
            b = self._live.get(uid)
            if b is None:
                filt = CentreFilter(tt, (cx, cy), "cv", 0.5, 0.05, (row[4] * 1000, row[5] * 1000), 1.0)
                b = ObjectBuilder(0, filt, cfg.roi_size, (self.context.width, self.context.height))
                self._live[uid] = b
                moves[uid] = (float(packet.t_start), tt, np.array([cx, cy]), np.array([cx, cy]))
            else:
                t0, _, c0, _ = moves.get(uid, (b.filter.t, 0, b.filter.s[:, 0].copy(), 0))
                if tt > b.filter.t:
                    b.filter.step(tt, (cx, cy))
                moves[uid] = (t0, tt, c0, b.filter.s[:, 0].copy())
        alive_uids = {int(u) for u, a in zip(self._c[:, UID], self._c[:, ALIVE]) if a}
        done = []
        for uid in list(self._live):
            if (
                uid not in alive_uids
                or uid not in moves
                and packet.t_end - self._live[uid].filter.t > 4 * cfg.update_interval_us
            ):
                s = self._finish(self._live.pop(uid))
                if s is not None:
                    done.append(s)
        live = [(self._live[u], moves[u]) for u in moves if u in self._live]
        if live:
            hand_out_events(packet, [b for b, _ in live], [m for _, m in live], cfg.roi_size / 2.0 + cfg.margin_px)
        return done

    def _settings(self) -> np.ndarray:
        """The configuration as the :data:`SETTINGS` vector of :func:`_run`."""
        cfg = self.config
        return SETTINGS.pack(
            radius=cfg.radius_px,
            mixing=cfg.mixing,
            vtau=cfg.velocity_tau_us,
            mtau=cfg.mass_tau_us,
            min_mass=cfg.min_mass,
            visible_mass=cfg.visible_mass,
            interval=float(cfg.update_interval_us),
        )

    def _finish(self, b: ObjectBuilder) -> ObjectSample | None:
        if b.filter.t - b.filter.t_first < self.config.min_lifetime_us:
            return None
        b.object_id = self._next_id
        self._next_id += 1
        return b.build(self.context.source if self.context else None)

    def finish(self) -> list[ObjectSample]:
        out = [s for s in (self._finish(b) for b in self._live.values()) if s is not None]
        self._live = {}
        return out
