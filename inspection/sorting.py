"""Sorting geometry: where and when an object's centre crosses the ejection line, and which nozzles cover it.

The ejection line is a segment ``p0 → p1`` in sensor pixels (usually outside the
view: the actuator sits downstream of the camera). The nozzle bar lies along it:
nozzle ``k`` is centred ``offset + k·pitch`` from ``p0`` along the line and
covers ``pitch`` of it. An object's centre follows its track state
(:class:`~evsort.inspection.objects.TrackState`) with constant velocity, or
constant acceleration, and crosses the line where the signed distance

    g(τ) = n·(p + v·τ + ½·a·τ²  −  p0)

first becomes zero (``n`` the line's unit normal, ``τ`` in ms after the state's
time). This module is pure arithmetic shared by the ``eject`` sorter stage and
:mod:`~evsort.inspection.sorting_sim`, which applies it to the ground-truth
motion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

from .errors import ConfigError
from .objects import TrackState

__all__ = ["Crossing", "EjectionLine", "crossing_roots", "crossing_sigma_us", "predict_crossing"]


@dataclass(frozen=True)
class Crossing:
    """Where and when the centre meets the line: time (µs), point (px), and position along the line (px from p0)."""

    t_us: float
    x_px: float
    y_px: float
    along_px: float


@dataclass(frozen=True)
class EjectionLine:
    """The ejection line in sensor pixels, with its nozzle bar.

    Parameters
    ----------
    p0, p1 : (float, float)
        End points in pixels (distinct).
    nozzles : int
        Nozzles on the bar.
    pitch_px : float
        Distance between neighbouring nozzles (each covers this much of the line).
    offset_px : float
        Distance along the line from ``p0`` to the centre of nozzle 0.
    """

    p0: tuple[float, float]
    p1: tuple[float, float]
    nozzles: int = 1
    pitch_px: float = 1.0
    offset_px: float = 0.0

    def __post_init__(self):
        if math.hypot(self.p1[0] - self.p0[0], self.p1[1] - self.p0[1]) <= 0:
            raise ConfigError(f"ejection line: its two points must differ, got {self.p0} and {self.p1}")

    @classmethod
    def from_units(cls, p0, p1, nozzles: int, pitch: float, offset: float, px_per_unit: float = 1.0) -> EjectionLine:
        """The line from points, pitch and offset given in millimetres (or any unit) with a px-per-unit calibration."""
        k = float(px_per_unit)
        return cls((p0[0] * k, p0[1] * k), (p1[0] * k, p1[1] * k), int(nozzles), pitch * k, offset * k)

    @cached_property  # read several times per decision; the line is frozen
    def length_px(self) -> float:
        return math.hypot(self.p1[0] - self.p0[0], self.p1[1] - self.p0[1])

    @cached_property  # read several times per decision; the line is frozen
    def direction(self) -> tuple[float, float]:
        """Unit vector from p0 to p1."""
        L = self.length_px
        return ((self.p1[0] - self.p0[0]) / L, (self.p1[1] - self.p0[1]) / L)

    @cached_property  # read several times per decision; the line is frozen
    def normal(self) -> tuple[float, float]:
        """Unit normal (the direction rotated by +90°)."""
        ux, uy = self.direction
        return (-uy, ux)

    def signed_distance(self, x: float, y: float) -> float:
        nx, ny = self.normal
        return nx * (x - self.p0[0]) + ny * (y - self.p0[1])

    def along(self, x: float, y: float) -> float:
        ux, uy = self.direction
        return ux * (x - self.p0[0]) + uy * (y - self.p0[1])

    def nozzles_for(self, along_px: float, width_px: float = 0.0) -> tuple[int, ...]:
        """Nozzles whose stretch of the line overlaps ``[along − width/2, along + width/2]`` (may be empty)."""
        lo = along_px - width_px / 2.0
        hi = along_px + width_px / 2.0
        # nozzle k covers [offset + (k - ½)·pitch, offset + (k + ½)·pitch)
        k0 = math.floor((lo - self.offset_px) / self.pitch_px + 0.5)
        k1 = math.floor((hi - self.offset_px) / self.pitch_px + 0.5)
        if width_px > 0 and (hi - self.offset_px) / self.pitch_px + 0.5 == k1:
            k1 -= 1  # an extent ending exactly on a border does not reach the next nozzle
        k0, k1 = max(k0, 0), min(k1, self.nozzles - 1)
        return tuple(range(k0, k1 + 1)) if k0 <= k1 else ()


def crossing_roots(c: float, b: float, a2: float) -> list[float]:
    """Real roots ``τ`` of ``c + b·τ + a2·τ²`` in increasing order."""
    if abs(a2) < 1e-15:
        return [] if b == 0 else [-c / b]
    disc = b * b - 4 * a2 * c
    if disc < 0:
        return []
    r = math.sqrt(disc)
    # the numerically stable pair (no cancellation when b ≫ a2·c)
    q = -0.5 * (b + math.copysign(r, b)) if b != 0 else -0.5 * r
    roots = [q / a2] if q == 0 else [q / a2, c / q]
    return sorted(roots)


def extrapolate(state: TrackState, t_us: float, accelerate: bool = True) -> tuple[float, float]:
    """Centre (x, y) at ``t_us`` following ``state`` (its acceleration ignored unless ``accelerate``)."""
    dt = (t_us - state.t_us) / 1000.0
    ax, ay = (state.ax_px_per_ms2, state.ay_px_per_ms2) if accelerate else (0.0, 0.0)
    return (
        state.x_px + state.vx_px_per_ms * dt + 0.5 * ax * dt * dt,
        state.y_px + state.vy_px_per_ms * dt + 0.5 * ay * dt * dt,
    )


def predict_crossing(
    state: TrackState,
    line: EjectionLine,
    model: str | None = None,
    past_us: float = 0.0,
    upstream: tuple[float, float] | None = None,
) -> Crossing | None:
    """When and where the centre following ``state`` meets ``line``.

    ``model`` ``"cv"`` ignores the state's acceleration; ``"ca"`` or None use it
    (a constant-velocity tracker's state has none). The first crossing at or after the state's time
    counts; failing that, the last one within ``past_us`` before it (an object
    already over the line); None when the path never meets the (infinite) line.
    With ``upstream`` (a point on the camera's side, e.g. the sensor's centre)
    only crossings away from that side count: an object never crosses back
    towards the camera.
    """
    accelerate = model != "cv"
    ax, ay = (state.ax_px_per_ms2, state.ay_px_per_ms2) if accelerate else (0.0, 0.0)
    nx, ny = line.normal
    c = line.signed_distance(state.x_px, state.y_px)
    b = nx * state.vx_px_per_ms + ny * state.vy_px_per_ms
    a2 = 0.5 * (nx * ax + ny * ay)
    if not math.isfinite(c):
        return None
    roots = crossing_roots(c, b, a2)
    if upstream is not None:
        side = line.signed_distance(*upstream)
        roots = [r for r in roots if (b + 2 * a2 * r) * side < 0]
    tau = None
    for r in roots:
        if r >= 0:
            tau = r
            break
    if tau is None:
        past = [r for r in roots if -past_us / 1000.0 <= r < 0]
        if not past:
            return None
        tau = past[-1]
    t = state.t_us + tau * 1000.0
    x, y = extrapolate(state, t, accelerate)
    return Crossing(t, x, y, line.along(x, y))


def crossing_sigma_us(
    state: TrackState, line: EjectionLine, crossing: Crossing, model: str | None = None
) -> float | None:
    """Standard deviation (µs) of the predicted crossing time, from the state's covariance.

    The spread of the centre's signed distance to the line at the crossing,
    ``var g(τ) = Σ_axis n_a² · bᵀ C_a b`` with ``b = (1, τ, τ²/2)``, divided by
    the speed across the line there. None when the state has no covariance or
    the path runs along the line.
    """
    cov = state.covariance
    if cov is None:
        return None
    accelerate = model != "cv"
    tau = (crossing.t_us - state.t_us) / 1000.0
    b = (1.0, tau, 0.5 * tau * tau if accelerate else 0.0)
    nx, ny = line.normal
    var = 0.0
    for n_a, C in ((nx, cov[0]), (ny, cov[1])):
        var += n_a * n_a * sum(b[i] * C[i][j] * b[j] for i in range(3) for j in range(3))
    ax, ay = (state.ax_px_per_ms2, state.ay_px_per_ms2) if accelerate else (0.0, 0.0)
    speed = abs(nx * (state.vx_px_per_ms + ax * tau) + ny * (state.vy_px_per_ms + ay * tau))
    if speed <= 1e-12 or not math.isfinite(var):
        return None
    return 1000.0 * math.sqrt(max(var, 0.0)) / speed
