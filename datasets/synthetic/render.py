"""Renderers of the two inspection scenes: a painted wooden ball, beans, and a conveyor belt.

Everything is rendered in *linear* intensity (1.0 = a white diffuse surface
under the scene's light) at pixel centres: pixel ``x`` has its centre at
coordinate ``x``. The numba functions render one pixel at a time so the
simulator can limit its work to the bounding boxes of the objects and the belt.

Objects are described by one row of float64 parameters (``P_*`` column indices
below), so the kernels take a plain 2-D array instead of Python objects.

Ball
    Orthographic view of a sphere of radius ``r``: the visible point under pixel
    offset ``(dx, dy)`` has the unit normal ``n = (dx/r, dy/r, sqrt(1-..))`` (``z``
    towards the camera). The ball spins about a unit axis ``k`` at ``ω`` rad/s;
    the surface point's body coordinates are ``b = R(-θ(t)) n`` (Rodrigues).
    Painted rings are bands ``|b·a_j - c_j| < w_j`` around body axes ``a_j``, each
    all round the ball. Two layouts: *parallel* rings share one axis (latitude
    bands, ``c_j`` spaced along it) and *great circles* each have their own axis
    (``c_j = 0``; meridians through a common pole, like stripes drawn round the
    ball's full circumference).
    Light is a diffuse dome: ``shade = ambient + (1-ambient)·max(n·l, 0)``.
Bean
    A pre-rendered sprite (intensity and coverage, oversampled ×2) in the bean's
    body frame, built once per bean by :func:`make_bean_sprite`, drawn with a
    rotation and bilinear sampling.
Belt
    A periodic texture in linear intensity, ``rows × period``, that slides along
    +x at the belt speed (:func:`make_belt_texture`).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from scipy.ndimage import gaussian_filter

KIND_BALL = 1
KIND_BEAN = 2

# Columns of an object parameter row (shared by both kinds where it makes sense).
P_KIND = 0
P_T0 = 1  # reference time of the motion, µs
P_X0 = 2  # centre at T0, px
P_Y0 = 3
P_VX = 4  # velocity at T0, px/s
P_VY = 5
P_AX = 6  # acceleration, px/s²
P_AY = 7
P_T_ON = 8  # first time the object is rendered, µs
P_T_OFF = 9  # last time the object is rendered, µs
P_RADIUS = 10  # bounding radius, px
# ball
P_KX, P_KY, P_KZ = 11, 12, 13  # spin axis (unit)
P_OMEGA = 14  # spin rate, rad/s
P_PHASE = 15  # spin angle at T0, rad
P_RAX, P_RAY, P_RAZ = 16, 17, 18  # parallel rings' axis / great circles' common pole, body coordinates (unit)
P_NRINGS = 19
P_RC0 = 20  # ring centres along the ring axis (3 slots), in units of the radius
P_RW0 = 23  # ring half-widths (3 slots)
P_ALBEDO = 26
P_RING_ALBEDO = 27
P_GRAIN_AMP = 28
P_GRAIN_FREQ = 29
P_GX, P_GY, P_GZ = 30, 31, 32  # grain direction (body, unit)
P_HX, P_HY, P_HZ = 33, 34, 35  # grain warp direction (body, unit)
P_LX, P_LY, P_LZ = 36, 37, 38  # light direction (camera, unit)
P_AMBIENT = 39
P_EDGE_SOFT = 40  # ring edge softness in units of the radius
P_RING_GREAT = 41  # 1: the rings are great circles with their own axes (else parallel rings around P_RA*)
P_RING_AXES = 42  # great circles: each ring's axis in body coordinates (3 slots of 3)
# bean
P_ANGLE = 11  # orientation at T0, rad (body +u axis from the image +x axis, towards +y)
P_ANG_VEL = 12  # in-plane rotation rate, rad/s
P_SPRITE = 13  # index into the sprite stack
P_SPRITE_SIZE = 14  # side of the sprite in sprite pixels
P_SPRITE_OS = 15  # sprite pixels per sensor pixel

N_PARAMS = 51

#: Ring edge softness used by default: about one pixel at the centre of a 40 px ball.
DEFAULT_EDGE_SOFT = 0.05


@numba.njit(cache=True, nogil=True, inline="always")
def object_centre(obj, j, t_us):
    """Centre ``(x, y)`` of object row ``j`` at time ``t_us`` (uniformly accelerated motion)."""
    tau = (t_us - obj[j, P_T0]) * 1e-6
    x = obj[j, P_X0] + obj[j, P_VX] * tau + 0.5 * obj[j, P_AX] * tau * tau
    y = obj[j, P_Y0] + obj[j, P_VY] * tau + 0.5 * obj[j, P_AY] * tau * tau
    return x, y


def object_centres(row: np.ndarray, t_us: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised :func:`object_centre` for one parameter row over many times."""
    tau = (np.asarray(t_us, dtype=np.float64) - row[P_T0]) * 1e-6
    x = row[P_X0] + row[P_VX] * tau + 0.5 * row[P_AX] * tau * tau
    y = row[P_Y0] + row[P_VY] * tau + 0.5 * row[P_AY] * tau * tau
    return x, y


@numba.njit(cache=True, nogil=True, inline="always")
def object_pose(obj, j, t_us):
    """Rotation angle of object ``j`` at ``t_us``: spin angle (ball) or in-plane angle (bean)."""
    tau = (t_us - obj[j, P_T0]) * 1e-6
    if obj[j, P_KIND] == KIND_BALL:
        return obj[j, P_PHASE] + obj[j, P_OMEGA] * tau
    return obj[j, P_ANGLE] + obj[j, P_ANG_VEL] * tau


@numba.njit(cache=True, nogil=True, inline="always")
def _clamp01(v):
    if v < 0.0:
        return 0.0
    if v > 1.0:
        return 1.0
    return v


@numba.njit(cache=True, nogil=True, inline="always")
def ball_pixel(obj, j, dx, dy, cos_t, sin_t):
    """Intensity and coverage of the ball of row ``j`` at pixel offset ``(dx, dy)`` from its centre.

    ``cos_t``/``sin_t`` are the cosine and sine of the spin angle at the render time.
    Returns ``(intensity, alpha)``; ``alpha`` is the pixel's coverage (anti-aliased rim).
    """
    r = obj[j, P_RADIUS]
    d = math.sqrt(dx * dx + dy * dy)
    alpha = _clamp01(r + 0.5 - d)
    if alpha <= 0.0:
        return 0.0, 0.0
    nx = dx / r
    ny = dy / r
    q = 1.0 - nx * nx - ny * ny
    if q < 0.0:
        # the anti-aliased rim lies just outside the silhouette: use the limb normal
        s = 1.0 / math.sqrt(nx * nx + ny * ny)
        nx *= s
        ny *= s
        q = 0.0
    nz = math.sqrt(q)
    # body coordinates b = R(-θ) n (Rodrigues with angle -θ)
    kx = obj[j, P_KX]
    ky = obj[j, P_KY]
    kz = obj[j, P_KZ]
    kdn = kx * nx + ky * ny + kz * nz
    cxn = ky * nz - kz * ny
    cyn = kz * nx - kx * nz
    czn = kx * ny - ky * nx
    omc = 1.0 - cos_t
    bx = nx * cos_t - cxn * sin_t + kx * kdn * omc
    by = ny * cos_t - cyn * sin_t + ky * kdn * omc
    bz = nz * cos_t - czn * sin_t + kz * kdn * omc
    # wood with a faint warped grain
    g = bx * obj[j, P_GX] + by * obj[j, P_GY] + bz * obj[j, P_GZ]
    h = bx * obj[j, P_HX] + by * obj[j, P_HY] + bz * obj[j, P_HZ]
    albedo = obj[j, P_ALBEDO] * (
        1.0 + obj[j, P_GRAIN_AMP] * math.sin(obj[j, P_GRAIN_FREQ] * g + 1.5 * math.sin(4.0 * h))
    )
    # painted rings
    great = obj[j, P_RING_GREAT] != 0.0
    s_ax = bx * obj[j, P_RAX] + by * obj[j, P_RAY] + bz * obj[j, P_RAZ]
    soft = obj[j, P_EDGE_SOFT]
    cov = 0.0
    for i in range(int(obj[j, P_NRINGS])):
        if great:
            q = P_RING_AXES + 3 * i
            s_ax = bx * obj[j, q] + by * obj[j, q + 1] + bz * obj[j, q + 2]
        e = abs(s_ax - obj[j, P_RC0 + i]) - obj[j, P_RW0 + i]
        c = _clamp01(0.5 - e / soft)
        if c > cov:
            cov = c
    albedo = albedo * (1.0 - cov) + obj[j, P_RING_ALBEDO] * cov
    ndl = nx * obj[j, P_LX] + ny * obj[j, P_LY] + nz * obj[j, P_LZ]
    if ndl < 0.0:
        ndl = 0.0
    amb = obj[j, P_AMBIENT]
    return albedo * (amb + (1.0 - amb) * ndl), alpha


@numba.njit(cache=True, nogil=True, inline="always")
def _bilinear(img, k, fr, fc):
    """Bilinear sample of ``img[k]`` at fractional (row, col); zero outside."""
    n = img.shape[1]
    r0 = int(math.floor(fr))
    c0 = int(math.floor(fc))
    wr = fr - r0
    wc = fc - c0
    v = 0.0
    for a in range(2):
        rr = r0 + a
        if rr < 0 or rr >= n:
            continue
        w_r = wr if a == 1 else 1.0 - wr
        for b in range(2):
            cc = c0 + b
            if cc < 0 or cc >= n:
                continue
            w_c = wc if b == 1 else 1.0 - wc
            v += w_r * w_c * img[k, rr, cc]
    return v


@numba.njit(cache=True, nogil=True, inline="always")
def bean_pixel(obj, j, dx, dy, cos_a, sin_a, spr_int, spr_alpha):
    """Intensity and coverage of the bean of row ``j`` at pixel offset ``(dx, dy)`` from its centre.

    ``cos_a``/``sin_a`` give the bean's in-plane angle at the render time.
    """
    k = int(obj[j, P_SPRITE])
    half = 0.5 * obj[j, P_SPRITE_SIZE]
    os_ = obj[j, P_SPRITE_OS]
    u = cos_a * dx + sin_a * dy
    v = -sin_a * dx + cos_a * dy
    fc = u * os_ + half - 0.5
    fr = v * os_ + half - 0.5
    a = _bilinear(spr_alpha, k, fr, fc)
    if a <= 0.0:
        return 0.0, 0.0
    # the sprite stores premultiplied intensity so bilinear sampling keeps the rim right
    return _bilinear(spr_int, k, fr, fc) / a, a


@numba.njit(cache=True, nogil=True, inline="always")
def belt_base(belt, shift):
    """Texture column under sensor column 0 when the belt has moved ``shift`` px (in ``[0, period)``)."""
    period = belt.shape[1]
    b = (-shift) % period
    if b < 0.0:
        b += period
    if b >= period:
        b -= period
    return b


@numba.njit(cache=True, nogil=True, inline="always")
def belt_pixel(belt, row, x, base):
    """Belt intensity at sensor column ``x`` (``0 <= x < period``) of belt row ``row``; ``base`` from
    :func:`belt_base`."""
    period = belt.shape[1]
    u = base + x
    if u >= period:
        u -= period
    c0 = int(u)
    w = u - c0
    c1 = c0 + 1
    if c1 >= period:
        c1 = 0
    return (1.0 - w) * belt[row, c0] + w * belt[row, c1]


# ---------------------------------------------------------------------------------
# Whole-image helpers (tests, previews, the data-set tools)


@numba.njit(cache=True, nogil=True)
def _render_object_image(obj, j, t_us, size, background, spr_int, spr_alpha, out):
    ang = object_pose(obj, j, t_us)
    c = math.cos(ang)
    s = math.sin(ang)
    half = (size - 1) / 2.0
    for yy in range(size):
        for xx in range(size):
            dx = xx - half
            dy = yy - half
            if obj[j, P_KIND] == KIND_BALL:
                val, a = ball_pixel(obj, j, dx, dy, c, s)
            else:
                val, a = bean_pixel(obj, j, dx, dy, c, s, spr_int, spr_alpha)
            out[yy, xx] = a * val + (1.0 - a) * background


def render_object_image(row: np.ndarray, t_us: float, size: int, *, background: float = 0.0,
                        sprite: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Render one object centred in a ``size × size`` image at time ``t_us``.

    Parameters
    ----------
    row : ndarray
        The object's parameter row (``N_PARAMS`` floats).
    t_us : float
        Time at which pose and spin are taken.
    size : int
        Side of the output image in pixels.
    background : float
        Linear intensity behind the object.
    sprite : (intensity, alpha), optional
        The bean's sprite (premultiplied intensity and coverage); required for beans.

    Returns
    -------
    ndarray of float32, shape (size, size)
        Linear intensity.
    """
    obj = np.ascontiguousarray(np.asarray(row, dtype=np.float64).reshape(1, -1)).copy()
    if sprite is None:
        spr_i = np.zeros((1, 1, 1), np.float32)
        spr_a = np.zeros((1, 1, 1), np.float32)
    else:
        spr_i = np.ascontiguousarray(sprite[0][None], dtype=np.float32)
        spr_a = np.ascontiguousarray(sprite[1][None], dtype=np.float32)
        obj[0, P_SPRITE] = 0
        obj[0, P_SPRITE_SIZE] = spr_i.shape[1]
    out = np.empty((size, size), np.float32)
    _render_object_image(obj, 0, float(t_us), int(size), float(background), spr_i, spr_a, out)
    return out


# ---------------------------------------------------------------------------------
# Procedural textures (numpy, built once per object / recording)

BEAN_OVERSAMPLE = 2


def _strokes(
    canvas: np.ndarray,
    rng: np.random.Generator,
    n: int,
    length: tuple[float, float],
    width: tuple[float, float],
    darkness: tuple[float, float],
    a: float,
    b: float,
    along_u: bool,
) -> None:
    """Paint ``n`` curved dark strokes into ``canvas`` (a darkness map in [0, 1], sprite pixels)."""
    S = canvas.shape[0]
    yy, xx = np.mgrid[0:S, 0:S].astype(np.float32)
    for _ in range(n):
        L = rng.uniform(*length)
        wdt = rng.uniform(*width)
        dark = rng.uniform(*darkness)
        # start inside the ellipse, head mostly along the bean's length
        rho = math.sqrt(rng.uniform(0.0, 0.8))
        phi = rng.uniform(0, 2 * math.pi)
        px, py = S / 2 + rho * a * math.cos(phi), S / 2 + rho * b * math.sin(phi)
        heading = (rng.normal(0.0, 0.35) if along_u else rng.uniform(0, 2 * math.pi)) + (
            math.pi if rng.random() < 0.5 else 0.0
        )
        steps = max(2, int(L / 2))
        pts = [(px, py)]
        for _ in range(steps):
            heading += rng.normal(0.0, 0.25)
            px += 2 * math.cos(heading)
            py += 2 * math.sin(heading)
            pts.append((px, py))
        pts = np.asarray(pts, np.float32)
        x0, y0 = pts.min(0) - wdt - 2
        x1, y1 = pts.max(0) + wdt + 2
        sl = (slice(max(int(y0), 0), min(int(y1) + 1, S)), slice(max(int(x0), 0), min(int(x1) + 1, S)))
        gx, gy = xx[sl], yy[sl]
        if gx.size == 0:
            continue
        dmin = np.full(gx.shape, np.inf, np.float32)
        for (ax_, ay_), (bx_, by_) in zip(pts[:-1], pts[1:]):
            vx, vy = bx_ - ax_, by_ - ay_
            t = np.clip(((gx - ax_) * vx + (gy - ay_) * vy) / max(vx * vx + vy * vy, 1e-6), 0, 1)
            d = np.hypot(gx - ax_ - t * vx, gy - ay_ - t * vy)
            np.minimum(dmin, d, out=dmin)
        cov = np.clip(wdt / 2 + 0.5 - dmin, 0, 1) * dark
        canvas[sl] = np.maximum(canvas[sl], cov)


def make_bean_sprite(rng: np.random.Generator, label: str, length_px: float, width_px: float, *,
                     albedo: float, pattern_albedo: float, light: tuple[float, float, float], ambient: float,
                     oversample: int = BEAN_OVERSAMPLE) -> tuple[np.ndarray, np.ndarray]:
    """Render a bean in its body frame (long axis along +u) as a sprite.

    Parameters
    ----------
    rng : numpy Generator
        Draws the outline wobble, the kidney bend and (Borlotti) the dots and streaks.
    label : {"white", "borlotti"}
        White beans are plain with faint mottling; Borlotti beans are cream with
        random dark dots and streaks.
    length_px, width_px : float
        Bean size on the sensor.
    albedo : float
        Base reflectance of the coat.
    pattern_albedo : float
        Reflectance of the Borlotti dots and streaks.
    light : (lx, ly, lz)
        Unit light direction in camera coordinates.
    ambient : float
        Diffuse share of the light.
    oversample : int
        Sprite pixels per sensor pixel.

    Returns
    -------
    (intensity, alpha) : ndarrays of float32, shape (S, S)
        Intensity premultiplied by coverage, and coverage in [0, 1].
    """
    os_ = oversample
    a = 0.5 * length_px * os_
    b = 0.5 * width_px * os_
    S = int(math.ceil(2 * a + 6 * os_))
    S += S % 2
    yy, xx = np.mgrid[0:S, 0:S].astype(np.float64)
    u = (xx + 0.5 - S / 2) / a
    v = (yy + 0.5 - S / 2) / b
    bend = rng.uniform(0.0, 0.22)
    v = v - bend * (u * u - 0.35)  # kidney shape: the long axis bows
    phi = np.arctan2(v, u)
    wob = np.ones_like(phi)
    for m in (2, 3, 4, 5):
        wob += rng.normal(0.0, 0.025) * np.cos(m * phi + rng.uniform(0, 2 * math.pi))
    rho = np.hypot(u, v) / wob
    # coverage with a one-sensor-pixel-wide anti-aliased rim
    rim = rho * min(a, b)
    alpha = np.clip((min(a, b) - rim) / os_ + 0.5, 0.0, 1.0)
    h = np.sqrt(np.clip(1.0 - rho * rho, 0.0, 1.0))
    gy, gx = np.gradient(h * b)
    nz = np.ones_like(h)
    nrm = np.sqrt(gx * gx + gy * gy + nz * nz)
    nx, ny, nz = -gx / nrm, -gy / nrm, nz / nrm
    lx, ly, lz = light
    ndl = np.clip(nx * lx + ny * ly + nz * lz, 0.0, 1.0)
    shade = ambient + (1.0 - ambient) * ndl
    # glossy coat: a soft highlight
    spec = 0.12 * np.clip(nx * lx + ny * ly + nz * lz, 0, 1) ** 24
    # coat reflectance: low-frequency mottling, then the pattern
    mott = gaussian_filter(rng.normal(0.0, 1.0, (S, S)), 3.0 * os_)
    mott /= max(float(mott.std()), 1e-9)
    refl = albedo * (1.0 + (0.02 if label == "white" else 0.05) * mott)
    if label == "borlotti":
        dark = np.zeros((S, S), np.float32)
        n_dots = int(rng.integers(12, 60))
        cy = S / 2 + rng.normal(0, 0.45, n_dots) * b
        cx = S / 2 + rng.normal(0, 0.45, n_dots) * a
        for x0, y0 in zip(cx, cy):
            rx = rng.uniform(0.6, 2.2) * os_
            ry = rx * rng.uniform(0.5, 1.0)
            th = rng.uniform(0, math.pi)
            c, s = math.cos(th), math.sin(th)
            du, dv = xx - x0, yy - y0
            q = ((c * du + s * dv) / rx) ** 2 + ((-s * du + c * dv) / ry) ** 2
            dark = np.maximum(dark, np.clip((1.0 - np.sqrt(q)) * rx / os_ + 0.5, 0, 1) * rng.uniform(0.6, 1.0))
        _strokes(
            dark, rng, int(rng.integers(3, 10)), (8 * os_, 30 * os_), (1.0 * os_, 3.0 * os_), (0.5, 1.0), a, b, True
        )
        refl = refl * (1.0 - dark) + pattern_albedo * dark
    intensity = (refl * shade + spec) * alpha
    return intensity.astype(np.float32), alpha.astype(np.float32)


def make_belt_texture(rng: np.random.Generator, rows: int, period: int, *, level: float, contrast: float,
                      specks_per_kpx: float, speck_contrast: float) -> np.ndarray:
    """A dark, faintly textured conveyor belt: ``rows × period`` linear intensity, periodic along x.

    Parameters
    ----------
    level : float
        Mean linear intensity of the belt.
    contrast : float
        Standard deviation of the smooth texture in log intensity.
    specks_per_kpx : float
        Density of small brighter specks (dust, wear) per 1000 pixels.
    speck_contrast : float
        Peak log-intensity contrast of a speck.
    """
    # anisotropic weave: longer correlation along the belt's travel
    tex = rng.normal(0.0, 1.0, (rows, period))
    tex = gaussian_filter(tex, (1.0, 3.0), mode="wrap")
    tex *= contrast / max(float(tex.std()), 1e-12)
    n_specks = rng.poisson(specks_per_kpx * rows * period / 1000.0)
    sp = np.zeros((rows, period))
    np.add.at(sp, (rng.integers(0, rows, n_specks), rng.integers(0, period, n_specks)), rng.uniform(0.3, 1.0, n_specks))
    sp = gaussian_filter(sp, 0.8, mode="wrap")
    if sp.max() > 0:
        sp *= speck_contrast / sp.max()
    return (level * np.exp(tex + sp)).astype(np.float32)
