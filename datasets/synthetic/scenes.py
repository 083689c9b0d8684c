"""The two inspection scenes and their plans: what passes the camera, when, and how.

A scene turns ``(objects, seed, parameters)`` into a :class:`ScenePlan` before
anything is rendered: the sensor draw (thresholds, noise rates, hot pixels),
every object's label, motion and appearance, and so the complete ground truth.

Free fall (``freefall``)
    Wooden balls of 10 mm (``diameter_px`` ≈ 40 on a 346×260 sensor at
    3500 px/m) with 0–3 painted rings, entering at the top and falling
    diagonally under gravity, leaving the fully visible region at
    ``exit_speed_m_s`` ≈ 1.3 m/s after ≈ 58 ms, spinning about a random axis.
    Black background, diffuse dome light. Labels ``rings_0`` … ``rings_3``.
Conveyor (``conveyor``)
    White and Borlotti beans of 13–17 mm at 4000 px/m, random pose, carried
    left to right at the belt speed (1.1 m/s) over a dark belt whose faint
    texture makes background events. Arrivals are random (a minimum gap plus an
    exponential one), so two beans are sometimes in view at once. Labels
    ``white``, ``borlotti``. Crowded belt (``beans_per_m`` > 0): beans are
    strewn over the belt at that mean density (a Poisson stream along the
    belt, uniform across it), several in view at once, neighbours
    ``min_gap_px`` apart or, with ``contact``, touching.

Ground truth (:attr:`ScenePlan.truth`, the ``.truth.json`` schema)
    Top level: ``scene``, ``seed``, ``sensor`` ``[w, h]``, ``duration_us``,
    ``roi_size``, ``classes``, ``noise_hz`` (per pixel), ``hot_pixels``
    ``[[x, y, rate_hz], ...]``, ``frames`` (``{"fps", "exposure_us"}`` or null),
    ``params`` (every generator parameter as given or defaulted, ranges as
    ``[lo, hi]``), ``resolved`` (the per-recording draws) and ``objects``: per
    object ``id``, ``label``, ``t_in_view_us`` ``[a, b]``,
    ``t_fully_visible_us`` ``[a, b]`` or null, ``track``, ``motion`` (``model``
    "ballistic" or "belt", ``t0_us``, ``p0_px``, ``v0_px_s``, ``a_px_s2`` — the
    centre is ``p0 + v0·τ + a·τ²/2`` with ``τ = (t - t0)/1e6`` — plus spin or
    pose) and ``appearance``.

    ``t_in_view_us``: the object's bounding square (side ``2·radius``) overlaps
    the sensor. ``t_fully_visible_us``: the ROI square of side ``roi_size``
    centred on the object — left column ``ceil(cx - roi/2)``, top row
    ``ceil(cy - roi/2)``, the tracker's and cropper's convention — lies inside
    the sensor; ``null`` if it never does. ``track``: ``[t_us, x, y]`` of the
    centre every millisecond of the in-view span (pixel ``x`` has its centre at
    ``x``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from evsort.inspection.errors import ConfigError

from . import render as R
from .noise import HotPixel
from .params import Spec, draw, resolve
from .pixel_model import PixelParams

G = 9.81
#: Grid on which spans are searched, µs.
_SPAN_GRID_US = 10.0
_CORNER_EPS = 1e-6

# Random-stream tags: one independent stream per purpose, keyed by the recording seed.
TAG_PLAN, TAG_PIXELS, TAG_NOISE, TAG_HOT, TAG_FRAMES, TAG_BELT, TAG_SPRITE = range(1, 8)


def stream(seed: int, *key: int) -> np.random.Generator:
    """The random stream of ``seed`` for a purpose ``key`` (e.g. ``TAG_NOISE, segment``)."""
    return np.random.default_rng([int(seed) & 0xFFFFFFFFFFFFFFFF, *key])


SENSOR_SPECS: dict[str, Spec] = {
    "threshold_on": Spec((0.25, 0.35), "nominal ON contrast threshold (log intensity)", minimum=0.01),
    "threshold_off": Spec((0.25, 0.35), "nominal OFF contrast threshold (log intensity)", minimum=0.01),
    "threshold_sigma": Spec(0.03, "per-pixel threshold mismatch, standard deviation"),
    "refractory_us": Spec((150.0, 400.0), "refractory period, µs"),
    "cutoff_hz": Spec((700.0, 1500.0), "photoreceptor bandwidth (first-order low-pass cut-off), Hz; 0 = unlimited"),
    "jitter_us": Spec((5.0, 20.0), "timestamp jitter, standard deviation, µs"),
    "dark": Spec(0.004, "dark-current floor in linear intensity", minimum=1e-6),
    "noise_hz": Spec((0.05, 0.3), "background-activity rate per pixel, Hz"),
    "noise_on_fraction": Spec((0.5, 0.7), "share of ON events in the background activity", maximum=1.0),
    "hot_pixels": Spec((0, 4), "number of hot pixels", integer=True),
    "hot_rate_hz": Spec((100.0, 1500.0), "rate of each hot pixel, Hz (drawn per hot pixel)", per_object=True),
    "hot_on_fraction": Spec(
        (0.7, 1.0), "share of ON events of a hot pixel (drawn per hot pixel)", per_object=True, maximum=1.0
    ),
    "frames": Spec(True, "render DAVIS APS frames", kind="bool"),
    "fps": Spec(25.0, "APS frame rate", minimum=0.1),
    "exposure_us": Spec((1000.0, 4000.0), "APS exposure time, µs", minimum=1.0),
    "frame_gain": Spec(230.0, "APS grey value per unit linear intensity"),
    "read_noise_dn": Spec(1.5, "APS read noise, grey values (standard deviation)"),
    "lead_in_us": Spec(10000.0, "time before the first object enters, µs"),
    "tail_us": Spec(10000.0, "time after the last object has left, µs"),
    "labels": Spec(
        None,
        "labels of the objects (default: all of the scene's classes); balanced: the objects cycle "
        "through this list, so one label per object gives exactly that multiset",
        kind="labels",
    ),
    "balanced": Spec(True, "labels cycle through the list, then shuffled (instead of independent draws)", kind="bool"),
}


@dataclass
class PlannedObject:
    """One object of a plan: its parameter row for the kernels and its ground truth."""

    id: int
    label: str
    row: np.ndarray
    truth: dict
    sprite_args: dict | None = None  # beans: arguments of make_bean_sprite (with "seed")

    @property
    def t_on(self) -> float:
        return float(self.row[R.P_T_ON])

    @property
    def t_off(self) -> float:
        return float(self.row[R.P_T_OFF])

    def sprite(self) -> tuple[np.ndarray, np.ndarray]:
        """The bean's sprite (built on demand; deterministic from the plan)."""
        if self.sprite_args is None:
            raise ValueError("only beans have sprites")
        args = dict(self.sprite_args)
        rng = np.random.default_rng(args.pop("seed"))
        return R.make_bean_sprite(rng, self.label, **args)


@dataclass
class ScenePlan:
    """Everything decided from the seed before rendering."""

    scene: str
    seed: int
    width: int
    height: int
    duration_us: int
    params: dict
    resolved: dict
    pixel: PixelParams
    noise_hz: float
    noise_on_fraction: float
    hot: list[HotPixel]
    frames: bool
    fps: float
    exposure_us: float
    frame_gain: float
    read_noise_dn: float
    step_us: float
    belt_every: int
    background: float
    belt: dict | None  # make_belt_texture arguments plus "y0", "rows", "speed_px_s"
    objects: list[PlannedObject]
    roi_size: int
    labels: tuple[str, ...]
    truth: dict = field(default_factory=dict)
    #: the belt runs this long before t = 0 so the recording starts in steady state
    pre_roll_us: float = 5000.0

    @property
    def settle_us(self) -> float:
        """How long after an edge passes a pixel keeps being sampled (low-pass tail)."""
        return max(5.0 * self.pixel.tau_us, self.step_us) + self.step_us


class Scene:
    """Base of a scene: parameter specs, labels, ROI size, and the planner."""

    name: ClassVar[str] = ""
    labels: ClassVar[tuple[str, ...]] = ()
    roi_size: ClassVar[int] = 0
    description: ClassVar[str] = ""
    SPECS: ClassVar[dict[str, Spec]] = {}

    @classmethod
    def specs(cls) -> dict[str, Spec]:
        return {**SENSOR_SPECS, **cls.SPECS}

    # -- planning --------------------------------------------------------------------
    @classmethod
    def plan(cls, objects: int, seed: int, width: int = 346, height: int = 260, **given) -> ScenePlan:
        """Decide the whole recording from the seed.

        Raises
        ------
        ConfigError
            Unknown parameter names, bad values, or a sensor too small for the scene.
        """
        if isinstance(objects, bool) or not isinstance(objects, (int, np.integer)) or objects < 0:
            raise ConfigError(f"objects must be an integer >= 0, got {objects!r}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ConfigError(f"seed must be an integer >= 0, got {seed!r}")
        width, height = int(width), int(height)
        if width < cls.roi_size or height < cls.roi_size or width > 65535 or height > 65535:
            raise ConfigError(
                f"sensor {width}x{height} cannot show a {cls.roi_size}x{cls.roi_size} ROI of the {cls.name} scene"
            )
        params = resolve(cls.specs(), given)
        labels = tuple(params["labels"] or cls.labels)
        bad = [lab for lab in labels if lab not in cls.labels]
        if bad or not labels:
            raise ConfigError(f"unknown label(s) {bad} for scene {cls.name}; known: {', '.join(cls.labels)}")
        rng = stream(seed, TAG_PLAN)
        specs = cls.specs()

        # per-recording values are drawn once, here; per-object ones at each pick
        res = {n: draw(params[n], sp, rng) for n, sp in specs.items() if not sp.per_object and sp.kind == "number"}

        def pick(name):
            sp = specs[name]
            return draw(params[name], sp, rng) if sp.per_object else res[name]

        pixel = PixelParams(
            threshold_on=res["threshold_on"],
            threshold_off=res["threshold_off"],
            threshold_sigma=res["threshold_sigma"],
            refractory_us=res["refractory_us"],
            cutoff_hz=res["cutoff_hz"],
            jitter_us=res["jitter_us"],
            dark=res["dark"],
        )
        hot = []
        taken = set()
        for _ in range(int(res["hot_pixels"])):
            while True:
                xy = (int(rng.integers(0, width)), int(rng.integers(0, height)))
                if xy not in taken:
                    taken.add(xy)
                    break
            hot.append(HotPixel(xy[0], xy[1], pick("hot_rate_hz"), pick("hot_on_fraction")))
        if params["balanced"]:
            seq = [labels[i % len(labels)] for i in range(objects)]
            rng.shuffle(seq)
        else:
            seq = [labels[int(i)] for i in rng.integers(0, len(labels), objects)]
        plan = ScenePlan(
            scene=cls.name,
            seed=int(seed),
            width=width,
            height=height,
            duration_us=0,
            params=params,
            resolved=res,
            pixel=pixel,
            noise_hz=res["noise_hz"],
            noise_on_fraction=res["noise_on_fraction"],
            hot=hot,
            frames=bool(params["frames"]),
            fps=res["fps"],
            exposure_us=min(res["exposure_us"], 1e6 / res["fps"]),
            frame_gain=res["frame_gain"],
            read_noise_dn=res["read_noise_dn"],
            step_us=0.0,
            belt_every=1,
            background=0.0,
            belt=None,
            objects=[],
            roi_size=cls.roi_size,
            labels=cls.labels,
        )
        cls._plan_scene(plan, seq, rng, pick)
        plan.truth = cls._truth(plan)
        return plan

    @classmethod
    def _plan_scene(cls, plan: ScenePlan, labels: list[str], rng: np.random.Generator, pick) -> None:
        raise NotImplementedError

    # -- ground truth ----------------------------------------------------------------
    @classmethod
    def _spans(cls, plan: ScenePlan, row: np.ndarray) -> tuple[list[int] | None, list[int] | None]:
        t = np.arange(row[R.P_T_ON], row[R.P_T_OFF] + _SPAN_GRID_US, _SPAN_GRID_US)
        x, y = R.object_centres(row, t)
        r = row[R.P_RADIUS]
        W, H = plan.width, plan.height
        inview = (x + r > -0.5) & (x - r < W - 0.5) & (y + r > -0.5) & (y - r < H - 0.5)
        roi = plan.roi_size
        left = np.ceil(x - roi / 2 - _CORNER_EPS)
        top = np.ceil(y - roi / 2 - _CORNER_EPS)
        full = (left >= 0) & (left + roi <= W) & (top >= 0) & (top + roi <= H)

        def span(mask):
            idx = np.flatnonzero(mask)
            if idx.size == 0:
                return None
            return [int(math.ceil(t[idx[0]])), int(math.floor(t[idx[-1]]))]

        return span(inview), span(full)

    @classmethod
    def _truth(cls, plan: ScenePlan) -> dict:
        objs = []
        for o in plan.objects:
            inview, full = cls._spans(plan, o.row)
            o.truth["t_in_view_us"] = inview
            o.truth["t_fully_visible_us"] = full
            if inview is not None:
                ts = np.arange(math.ceil(inview[0] / 1000) * 1000, inview[1] + 1, 1000, dtype=np.int64)
                x, y = R.object_centres(o.row, ts)
                o.truth["track"] = [[int(a), round(float(b), 3), round(float(c), 3)] for a, b, c in zip(ts, x, y)]
            else:
                o.truth["track"] = []
            objs.append({"id": o.id, "label": o.label, **o.truth})
        params = {k: v for k, v in plan.params.items()}
        return {
            "scene": plan.scene,
            "seed": plan.seed,
            "sensor": [plan.width, plan.height],
            "duration_us": plan.duration_us,
            "roi_size": plan.roi_size,
            "classes": list(plan.labels),
            "noise_hz": plan.noise_hz,
            "hot_pixels": [[h.x, h.y, round(h.rate_hz, 3)] for h in plan.hot],
            "frames": {"fps": plan.fps, "exposure_us": plan.exposure_us} if plan.frames else None,
            "params": params,
            "resolved": {
                **{k: (round(v, 6) if isinstance(v, float) else v) for k, v in plan.resolved.items()},
                "step_us": plan.step_us,
                "belt_every": plan.belt_every,
            },
            "objects": objs,
        }


def _unit(v) -> list[float]:
    v = np.asarray(v, dtype=np.float64)
    return list(v / np.linalg.norm(v))


def _random_unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.standard_normal(3)
    return v / np.linalg.norm(v)


def _meridian_axes(rng: np.random.Generator, pole: np.ndarray, n: int, jitter_deg: float) -> list[np.ndarray]:
    """Axes of ``n`` great circles through ``pole`` (meridians), evenly spaced by 180°/n from a random start, each
    moved by up to ``jitter_deg`` (a meridian's axis is perpendicular to the pole)."""
    u = np.cross(pole, _random_unit(rng))
    u /= np.linalg.norm(u)
    v = np.cross(pole, u)
    phi0 = rng.uniform(0.0, math.pi)
    out = []
    for k in range(n):
        phi = phi0 + k * math.pi / max(n, 1) + math.radians(rng.uniform(-jitter_deg, jitter_deg))
        out.append(math.cos(phi) * u + math.sin(phi) * v)
    return out


def _light(rng: np.random.Generator, tilt_deg: float) -> np.ndarray:
    tilt = math.radians(tilt_deg)
    az = rng.uniform(0, 2 * math.pi)
    return np.array([math.sin(tilt) * math.cos(az), math.sin(tilt) * math.sin(az), math.cos(tilt)])


class FreeFallScene(Scene):
    """Painted wooden balls falling diagonally through the view (the paper's ball data set)."""

    name = "freefall"
    labels = ("rings_0", "rings_1", "rings_2", "rings_3")
    roi_size = 60
    description = "wooden balls with 0-3 painted rings in free fall, black background"
    SPECS = {
        "step_us": Spec(100.0, "render step, µs", minimum=1.0),
        "px_per_m": Spec(3500.0, "image scale at the ball plane, px/m", minimum=1.0),
        "diameter_px": Spec((36.0, 44.0), "ball diameter on the sensor, px", per_object=True, minimum=4.0),
        "exit_speed_m_s": Spec(
            (1.2, 1.4), "speed when the ball leaves the fully visible region, m/s", per_object=True, minimum=0.01
        ),
        "angle_deg": Spec(
            (10.0, 28.0), "angle of the exit velocity from vertical, degrees", per_object=True, maximum=80.0
        ),
        "spin_hz": Spec((10.0, 35.0), "spin rate, revolutions per second", per_object=True),
        "min_gap_ms": Spec(40.0, "minimum time between two balls entering, ms"),
        "mean_gap_ms": Spec(30.0, "mean of the exponential extra gap between balls, ms"),
        "background_level": Spec((0.01, 0.03), "linear intensity of the black background"),
        "wood_albedo": Spec((0.45, 0.65), "reflectance of the wood", per_object=True, maximum=1.0),
        "ring_albedo": Spec((0.06, 0.14), "reflectance of the paint", per_object=True, maximum=1.0),
        "ring_halfwidth": Spec(
            (0.10, 0.16), "ring half-width along the ring axis, in ball radii", per_object=True, maximum=0.3
        ),
        "ring_spacing": Spec(
            (0.45, 0.6),
            "distance between ring centres along the ring axis, in ball radii",
            per_object=True,
            maximum=0.6,
        ),
        "great_circle_share": Spec(
            0.0,
            "probability that a ball's rings are great circles through a common pole (meridians, each round the "
            "full circumference) instead of parallel rings around one axis",
            maximum=1.0,
        ),
        "meridian_jitter_deg": Spec(
            (0.0, 10.0),
            "great circles: deviation of each meridian from even spacing (hand painting), degrees",
            per_object=True,
            maximum=90.0,
        ),
        "grain_amp": Spec((0.03, 0.08), "relative amplitude of the wood grain", per_object=True, maximum=0.5),
        "grain_freq": Spec((10.0, 25.0), "spatial frequency of the grain, radians per radius", per_object=True),
        "ambient": Spec((0.45, 0.65), "diffuse share of the dome light", per_object=True, maximum=1.0),
        "light_tilt_deg": Spec(
            (0.0, 25.0), "tilt of the main light from the optical axis, degrees", per_object=True, maximum=80.0
        ),
    }

    @classmethod
    def _plan_scene(cls, plan, labels, rng, pick):
        W, H = plan.width, plan.height
        plan.step_us = pick("step_us")
        plan.belt_every = 1
        plan.background = pick("background_level")
        plan.resolved["background_level"] = plan.background
        s = pick("px_per_m")
        g = G * s
        roi = plan.roi_size
        t_entry = float(round(plan.resolved["lead_in_us"]))
        settle = plan.settle_us
        for i, lab in enumerate(labels):
            d = pick("diameter_px")
            r = d / 2
            y_top = -r - 2.0  # just above the sensor
            y_a = roi / 2 - 0.5  # fully visible from here ...
            y_b = H - 0.5 - roi / 2  # ... to here
            for _attempt in range(100):
                # falling through the view alone gains sqrt(2 g h): exit speed and angle are redrawn
                # together until the ball enters moving downwards
                v_exit = pick("exit_speed_m_s") * s
                th = math.radians(pick("angle_deg"))
                vx = v_exit * math.sin(th)
                vy_b = v_exit * math.cos(th)
                vy_top2 = vy_b**2 - 2 * g * (y_b - y_top)
                if vy_top2 <= (0.2 * vy_b) ** 2:
                    continue  # would have to rise into view: too flat
                vy_top = math.sqrt(vy_top2)
                t_a = (math.sqrt(vy_top**2 + 2 * g * (y_a - y_top)) - vy_top) / g
                t_b = (vy_b - vy_top) / g
                dx = vx * (t_b - t_a)
                lo, hi = roi / 2 + 2, W - roi / 2 - 2 - dx
                if hi > lo:
                    break
            else:
                raise ConfigError(
                    "free fall: no ball path enters from the top and keeps the ROI inside the sensor; "
                    "lower angle_deg or raise exit_speed_m_s"
                )
            sign = 1.0 if rng.random() < 0.5 else -1.0
            x_a = rng.uniform(lo, hi)
            if sign < 0:
                x_a = W - 1 - x_a
            vx *= sign
            x_top = x_a - vx * t_a
            # leaves the sensor when the top of the ball passes the last row
            y_gone = H - 0.5 + r + 1
            t_gone = (math.sqrt(vy_top**2 + 2 * g * (y_gone - y_top)) - vy_top) / g
            spin = _random_unit(rng)
            omega = 2 * math.pi * pick("spin_hz")
            ring_axis = _random_unit(rng)
            n_rings = int(lab.split("_")[1])
            spacing = pick("ring_spacing")
            centres = [spacing * (k - (n_rings - 1) / 2) for k in range(n_rings)]
            widths = [pick("ring_halfwidth") for _ in range(n_rings)]
            share = pick("great_circle_share")
            great = share >= 1.0 or (share > 0.0 and rng.random() < share)
            axes = [ring_axis] * n_rings
            if great:
                axes = _meridian_axes(rng, ring_axis, n_rings, pick("meridian_jitter_deg"))
                centres = [0.0] * n_rings
            grain = _random_unit(rng)
            warp = _random_unit(rng)
            light = _light(rng, pick("light_tilt_deg"))
            row = np.zeros(R.N_PARAMS)
            row[R.P_KIND] = R.KIND_BALL
            row[R.P_T0] = t_entry
            row[R.P_X0], row[R.P_Y0] = x_top, y_top
            row[R.P_VX], row[R.P_VY] = vx, vy_top
            row[R.P_AX], row[R.P_AY] = 0.0, g
            row[R.P_T_ON] = t_entry - plan.step_us
            row[R.P_T_OFF] = t_entry + t_gone * 1e6 + settle
            row[R.P_RADIUS] = r
            row[R.P_KX : R.P_KZ + 1] = spin
            row[R.P_OMEGA] = omega
            row[R.P_PHASE] = rng.uniform(0, 2 * math.pi)
            row[R.P_RAX : R.P_RAZ + 1] = ring_axis
            row[R.P_NRINGS] = n_rings
            row[R.P_RING_GREAT] = float(great)
            for k in range(n_rings):
                row[R.P_RC0 + k] = centres[k]
                row[R.P_RW0 + k] = widths[k]
                if great:
                    row[R.P_RING_AXES + 3 * k : R.P_RING_AXES + 3 * k + 3] = axes[k]
            row[R.P_ALBEDO] = pick("wood_albedo")
            row[R.P_RING_ALBEDO] = pick("ring_albedo")
            row[R.P_GRAIN_AMP] = pick("grain_amp")
            row[R.P_GRAIN_FREQ] = pick("grain_freq")
            row[R.P_GX : R.P_GZ + 1] = grain
            row[R.P_HX : R.P_HZ + 1] = warp
            row[R.P_LX : R.P_LZ + 1] = light
            row[R.P_AMBIENT] = pick("ambient")
            row[R.P_EDGE_SOFT] = max(R.DEFAULT_EDGE_SOFT, 1.0 / r)
            truth = {
                "motion": {
                    "model": "ballistic",
                    "t0_us": int(round(t_entry)),
                    "p0_px": [round(x_top, 4), round(y_top, 4)],
                    "v0_px_s": [round(vx, 4), round(vy_top, 4)],
                    "a_px_s2": [0.0, round(g, 4)],
                    "px_per_m": s,
                    "exit_speed_m_s": round(v_exit / s, 5),
                    "spin_axis": [round(v, 6) for v in spin],
                    "spin_hz": round(omega / (2 * math.pi), 5),
                    "spin_phase_rad": round(float(row[R.P_PHASE]), 6),
                },
                "appearance": {
                    "diameter_px": round(d, 4),
                    "rings": n_rings,
                    "ring_layout": "great_circles" if great else "parallel",
                    "ring_axis": [round(v, 6) for v in ring_axis],
                    "ring_axes": [[round(float(v), 6) for v in a] for a in axes],
                    "ring_centres": [round(c, 5) for c in centres],
                    "ring_halfwidths": [round(w, 5) for w in widths],
                    "wood_albedo": round(float(row[R.P_ALBEDO]), 5),
                    "ring_albedo": round(float(row[R.P_RING_ALBEDO]), 5),
                },
            }
            plan.objects.append(PlannedObject(i, lab, row, truth))
            # whole microseconds: the truth's t0_us is then exact
            t_entry += float(round((pick("min_gap_ms") + rng.exponential(max(pick("mean_gap_ms"), 1e-9))) * 1000.0))
        last = max((o.t_off for o in plan.objects), default=plan.resolved["lead_in_us"])
        plan.duration_us = int(math.ceil(last + plan.resolved["tail_us"]))


class ConveyorScene(Scene):
    """White and Borlotti beans on a dark moving belt (the paper's bean data set)."""

    name = "conveyor"
    labels = ("white", "borlotti")
    roi_size = 90
    description = "white vs Borlotti beans on a dark textured conveyor belt at 1.1 m/s"
    SPECS = {
        "step_us": Spec(200.0, "render step of the beans, µs", minimum=1.0),
        "belt_every": Spec(4, "the belt is rendered every this many steps", integer=True, minimum=1),
        "px_per_m": Spec(4000.0, "image scale on the belt, px/m", minimum=1.0),
        "belt_speed_m_s": Spec(1.1, "belt speed, m/s", minimum=0.0),
        "bean_slip": Spec(
            0.01, "relative spread of a bean's speed around the belt speed (standard deviation)", maximum=0.5
        ),
        "belt_top": Spec(30, "first sensor row of the belt", integer=True),
        "belt_bottom": Spec(230, "last sensor row of the belt", integer=True),
        "belt_level": Spec((0.04, 0.07), "mean linear intensity of the belt"),
        "belt_contrast": Spec((0.02, 0.05), "standard deviation of the belt texture, log intensity"),
        "belt_specks_per_kpx": Spec((0.3, 1.0), "bright specks on the belt per 1000 px"),
        "belt_speck_contrast": Spec((0.3, 0.6), "peak log contrast of a speck"),
        "background_level": Spec(0.01, "linear intensity beside the belt"),
        "length_mm": Spec((13.0, 17.0), "bean length, mm", per_object=True, minimum=1.0),
        "aspect": Spec((0.55, 0.7), "bean width / length", per_object=True, maximum=1.0),
        "white_albedo": Spec((0.8, 0.92), "reflectance of a white bean", per_object=True, maximum=1.0),
        "borlotti_albedo": Spec(
            (0.65, 0.8), "reflectance of a Borlotti bean's cream coat", per_object=True, maximum=1.0
        ),
        "pattern_albedo": Spec(
            (0.15, 0.35), "reflectance of the Borlotti dots and streaks", per_object=True, maximum=1.0
        ),
        "rotation_deg_s": Spec(
            (-30.0, 30.0), "in-plane rotation rate of a bean, degrees/s", per_object=True, minimum=None
        ),
        "ambient": Spec((0.5, 0.7), "diffuse share of the ring light", per_object=True, maximum=1.0),
        "light_tilt_deg": Spec(
            (0.0, 20.0), "tilt of the main light from the optical axis, degrees", per_object=True, maximum=80.0
        ),
        "min_gap_px": Spec(8.0, "minimum clearance between consecutive beans along the belt, px"),
        "mean_gap_ms": Spec(60.0, "mean of the exponential extra gap between beans, ms"),
        "beans_per_m": Spec(
            0.0,
            "crowded belt: mean beans per metre of belt, placed anywhere across it (0: one after "
            "another, min_gap_px and mean_gap_ms apart)",
            minimum=0.0,
        ),
        "contact": Spec(
            False,
            "crowded belt: beans may touch (their outlines may meet; else their bounding circles stay "
            "min_gap_px apart)",
            kind="bool",
        ),
    }

    @classmethod
    def _plan_scene(cls, plan, labels, rng, pick):
        W, H = plan.width, plan.height
        plan.step_us = pick("step_us")
        plan.belt_every = int(pick("belt_every"))
        plan.background = pick("background_level")
        s = pick("px_per_m")
        v_belt = pick("belt_speed_m_s") * s
        y0, y1 = int(pick("belt_top")), int(pick("belt_bottom"))
        y0, y1 = max(y0, 0), min(y1, H - 1)
        if y1 - y0 + 1 < cls.roi_size:
            raise ConfigError(f"conveyor: belt rows {y0}..{y1} are narrower than a bean ROI ({cls.roi_size} px)")
        plan.belt = {
            "y0": y0,
            "rows": y1 - y0 + 1,
            "period": max(4096, 2 * W),
            "speed_px_s": v_belt,
            "level": pick("belt_level"),
            "contrast": pick("belt_contrast"),
            "specks_per_kpx": pick("belt_specks_per_kpx"),
            "speck_contrast": pick("belt_speck_contrast"),
        }
        plan.resolved.update({k: plan.belt[k] for k in ("level", "contrast", "specks_per_kpx", "speck_contrast")})
        plan.resolved["background_level"] = plan.background
        settle = plan.settle_us
        t_entry = float(round(plan.resolved["lead_in_us"]))
        prev_r = None
        crowded = plan.params["beans_per_m"] > 0
        if crowded and v_belt <= 0:
            raise ConfigError("conveyor: the belt must move (belt_speed_m_s > 0)")
        placed: list[tuple] = []  # crowded belt: (belt position px, yc, r, half length, half width, angle) so far
        u_next = 0.0
        for i, lab in enumerate(labels):
            length = pick("length_mm") * s / 1000.0
            width = length * pick("aspect")
            r = 0.56 * length + 1.0  # bounds the bent, wobbly outline at any angle
            half_roi = cls.roi_size / 2
            y_lo, y_hi = max(y0 + r, half_roi), min(y1 - r, H - 1 - half_roi)
            if crowded:
                # beans ride the belt without slip (neighbours keep their distance); the belt position u
                # (px behind the first bean) sets the entry time
                v = v_belt
                u_next += rng.exponential(s / plan.params["beans_per_m"])
                yc = rng.uniform(y_lo, y_hi)
                angle = rng.uniform(0, 2 * math.pi)
                bean = (yc, r, length / 2, width / 2, angle)
                u = _free_belt_position(placed, u_next, bean, plan.params["contact"], pick("min_gap_px"))
                placed.append((u, *bean))
                t_entry = float(round(plan.resolved["lead_in_us"] + u / v * 1e6))
            else:
                v = v_belt * (1.0 + rng.normal(0.0, pick("bean_slip")))
                if v <= 0:
                    raise ConfigError("conveyor: the belt must move (belt_speed_m_s > 0)")
                if prev_r is not None:
                    t_entry += float(
                        math.ceil(
                            ((prev_r + r + pick("min_gap_px")) / v) * 1e6
                            + rng.exponential(max(pick("mean_gap_ms"), 1e-9)) * 1000.0
                        )
                    )
                prev_r = r
                yc = rng.uniform(y_lo, y_hi)
            x_start = -r - 2.0
            t_gone = (W - 0.5 + r + 1 - x_start) / v
            if not crowded:
                angle = rng.uniform(0, 2 * math.pi)
            ang_vel = math.radians(pick("rotation_deg_s"))
            albedo = pick("white_albedo") if lab == "white" else pick("borlotti_albedo")
            pattern = pick("pattern_albedo")
            light = _light(rng, pick("light_tilt_deg"))
            ambient = pick("ambient")
            sprite_seed = [int(plan.seed), TAG_SPRITE, i]
            row = np.zeros(R.N_PARAMS)
            row[R.P_KIND] = R.KIND_BEAN
            row[R.P_T0] = t_entry
            row[R.P_X0], row[R.P_Y0] = x_start, yc
            row[R.P_VX], row[R.P_VY] = v, 0.0
            row[R.P_T_ON] = t_entry - plan.step_us * plan.belt_every
            row[R.P_T_OFF] = t_entry + t_gone * 1e6 + settle
            row[R.P_RADIUS] = r
            row[R.P_ANGLE] = angle
            row[R.P_ANG_VEL] = ang_vel
            row[R.P_SPRITE_OS] = R.BEAN_OVERSAMPLE
            args = {
                "seed": sprite_seed,
                "length_px": length,
                "width_px": width,
                "albedo": albedo,
                "pattern_albedo": pattern,
                "light": tuple(float(c) for c in light),
                "ambient": ambient,
            }
            truth = {
                "motion": {
                    "model": "belt",
                    "t0_us": int(round(t_entry)),
                    "p0_px": [round(x_start, 4), round(yc, 4)],
                    "v0_px_s": [round(v, 4), 0.0],
                    "a_px_s2": [0.0, 0.0],
                    "px_per_m": s,
                    "speed_m_s": round(v / s, 5),
                    "angle_deg": round(math.degrees(angle), 4),
                    "rotation_deg_s": round(math.degrees(ang_vel), 4),
                },
                "appearance": {
                    "length_px": round(length, 4),
                    "width_px": round(width, 4),
                    "albedo": round(albedo, 5),
                    "pattern_albedo": round(pattern, 5) if lab == "borlotti" else None,
                },
            }
            plan.objects.append(PlannedObject(i, lab, row, truth, sprite_args=args))
        last = max((o.t_off for o in plan.objects), default=plan.resolved["lead_in_us"])
        plan.duration_us = int(math.ceil(last + plan.resolved["tail_us"]))


def _bean_reach(half_len: float, half_wid: float, angle: float, direction: float) -> float:
    """How far a bean's outline reaches from its centre in ``direction`` (radians): its ellipse, 8 % larger for the
    bent, wobbly outline, plus half a pixel."""
    phi = direction - angle
    a, b = half_len, half_wid
    return 1.08 * a * b / math.hypot(b * math.cos(phi), a * math.sin(phi)) + 0.5


def _free_belt_position(placed: list[tuple], u: float, bean: tuple, contact: bool, gap: float) -> float:
    """The first belt position from ``u`` on where ``bean`` (``yc, r, half length, half width, angle``) overlaps
    none of ``placed``.

    Without ``contact`` the bounding circles (radius ``r``) stay ``gap`` apart;
    with it the outlines, approximated by their reach along the line between
    the centres (:func:`_bean_reach`), may touch — side by side or end to end.
    """
    yc, r, hl, hw, ang = bean
    while True:
        for pu, py, pr, phl, phw, pang in placed:
            dy = yc - py
            du = u - pu
            need = pr + r + (0.0 if contact else gap)
            if abs(dy) >= need or abs(du) >= need or math.hypot(du, dy) >= need:
                continue
            if not contact:
                u = pu + math.sqrt(need * need - dy * dy) + 1e-6  # just behind it
                break
            # the belt position grows along -x of the image (a bean further back enters later), so the
            # direction from the placed bean to this one in image coordinates is (-du, dy)
            d = math.atan2(dy, -du)
            if math.hypot(du, dy) < _bean_reach(phl, phw, pang, d) + _bean_reach(hl, hw, ang, d + math.pi):
                u += 0.5
                break
        else:
            return u


#: The scenes by name.
SCENES: dict[str, type[Scene]] = {FreeFallScene.name: FreeFallScene, ConveyorScene.name: ConveyorScene}


def get_scene(name: str) -> type[Scene]:
    """The scene class called ``name``; :class:`ConfigError` naming the known scenes otherwise."""
    try:
        return SCENES[name]
    except KeyError:
        raise ConfigError(f"unknown scene {name!r}; known: {', '.join(SCENES)}") from None
